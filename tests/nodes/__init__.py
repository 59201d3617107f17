"""Tiny helper nodes for system tests (not part of the product)."""
