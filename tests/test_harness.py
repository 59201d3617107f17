"""The test harness itself: a crashed node process is reported with its stderr."""
from ros_harness import NodeProcess, stop_all, wait_for


def test_a_process_that_exits_non_zero_is_reported_with_its_stderr(tmp_path, ros_domain_id):
    p = NodeProcess('json.tool', ros_domain_id, tmp_path, args=['/nonexistent'])
    p.wait(30)
    problems = stop_all([p])
    assert len(problems) == 1
    assert 'exited 2' in problems[0] and "can't open '/nonexistent'" in problems[0]


def test_a_process_killed_on_purpose_is_not_a_crash(tmp_path, ros_domain_id):
    p = NodeProcess('http.server', ros_domain_id, tmp_path, args=['--bind', '127.0.0.1', '0'])
    wait_for(p.alive, 5.0)
    p.kill()
    assert stop_all([p]) == []
