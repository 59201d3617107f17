# gr-robot: `make demo` runs the closed-loop simulation, `make test` the tests. Both set up first.
SHELL := /bin/bash
.DEFAULT_GOAL := help
# Tests, benchmarks and demos never leave this machine: loopback discovery only.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
RUN := source ./env.sh &&

.PHONY: help setup demo test test-portability test-accuracy bench soak lint clean

help:
	@echo 'make setup  venv with pinned deps + colcon build of ros_ws (idempotent)'
	@echo 'make demo   closed-loop Schwarzschild simulation, results in runs/demo/'
	@echo 'make test   every package test and system test (pytest: 2 workers, the ROS-free package'
	@echo '            tests again without AVX-512 kernels, then the serial ones)'
	@echo 'make test-portability  only the ROS-free package tests without AVX-512 kernels'
	@echo 'make test-accuracy  the accuracy suite: reach-map sweeps, calibration runs, the budget'
	@echo '            against the closed loop (not in make test; CI runs both)'
	@echo 'make bench  benchmarks, JSON and SUMMARY.md in benchmarks/results/'
	@echo 'make soak   30 min accelerated sim with recording (SOAK_ARGS=--quick: 2 min)'
	@echo 'make lint   flake8 with ament_flake8 settings'

setup:
	@bash tools/setup.sh

demo: setup
	@$(RUN) ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-77} gr-demo --out runs/demo && \
	    ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-77} gr-demo --out runs/demo/membrane --design \
	    --spacetime schwarzschild_strong --imu-rate-hz 100 --state-source tilt --orbits 3 --no-record

test: setup
	@$(RUN) python tools/run_tests.py $(PYTEST_ARGS)

test-portability: setup
	@$(RUN) python tools/run_tests.py --portability $(PYTEST_ARGS)

test-accuracy: setup
	@$(RUN) python tools/run_tests.py --accuracy $(PYTEST_ARGS)

bench: setup
	@$(RUN) python -m pip install --quiet --disable-pip-version-check \
	    -r requirements/bench.txt -c constraints.txt && \
	    ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-78} python benchmarks/run_all.py $(BENCH_ARGS)

soak: setup
	@$(RUN) ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-79} python benchmarks/soak.py $(SOAK_ARGS) && \
	    python benchmarks/run_all.py --summary-only

lint: setup
	@$(RUN) python -m flake8 src tests benchmarks tools

clean:
	rm -rf ros_ws/build ros_ws/install ros_ws/log .bin
