"""Tests that use the real ros2 CLI and ros2 launch skip, with the reason, where none exists."""

import pytest

from ros2_cli import CliMissing, cli_environment, ros2_daemon


@pytest.fixture(scope="session")
def cli_env(tmp_path_factory):
    try:
        env = cli_environment()
    except CliMissing as exc:
        pytest.skip(f"no ros2 command line: {exc}")
    with ros2_daemon(env, tmp_path_factory.mktemp("ros2_daemon") / "daemon.log"):
        yield env
