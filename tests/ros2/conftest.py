"""The real-router fixtures of tests/runtime, for the ROS 2 tests that need a router."""

from tests.runtime.conftest import start_router  # noqa: F401 - a fixture, found by name
