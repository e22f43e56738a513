"""Tests that use the real ros2 CLI and ros2 launch skip, with the reason, where none exists."""

import pytest

from ros2_cli import CliMissing, cli_environment


@pytest.fixture(scope="session")
def cli_env() -> dict:
    try:
        return cli_environment()
    except CliMissing as exc:
        pytest.skip(f"no ros2 command line: {exc}")
