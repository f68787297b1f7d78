"""`bobmimic metrics` says what went wrong: login problems, and what it wrote or printed."""

import contextlib
import io

import pytest

from services.cli import main
from tests.support import free_endpoint


@pytest.fixture
def anonymous(monkeypatch):
    """Clear the Zenoh credentials the shell may hold."""
    for name in ("USER", "PASSWORD", "PASSWORD_FILE"):
        monkeypatch.delenv(f"BOBMIMIC_ZENOH_{name}", raising=False)
    return monkeypatch


def metrics(*flags: str) -> tuple[int, str]:
    """Run `bobmimic metrics` against a port with no router; return (exit code, stderr)."""
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        code = main(["metrics", "--connect", free_endpoint(), "--timeout", "1", *flags])
    return code, err.getvalue()


def test_a_missing_password_file_is_named_not_taken_for_a_missing_router(anonymous, tmp_path):
    missing = tmp_path / "operator-password"
    anonymous.setenv("BOBMIMIC_ZENOH_USER", "operator")
    anonymous.setenv("BOBMIMIC_ZENOH_PASSWORD_FILE", str(missing))
    code, err = metrics()
    assert code == 1 and err.count("\n") == 1
    assert f"cannot read BOBMIMIC_ZENOH_PASSWORD_FILE={missing}: No such file" in err
    assert "no router reachable" not in err


def test_no_router_says_the_credentials_may_be_refused_only_when_there_are_some(anonymous):
    code, err = metrics()
    assert code == 1 and "no router reachable at" in err and "credentials" not in err
    anonymous.setenv("BOBMIMIC_ZENOH_USER", "operator")
    anonymous.setenv("BOBMIMIC_ZENOH_PASSWORD", "wrong")
    code, err = metrics()
    assert code == 1 and err.count("\n") == 1 and "no router reachable at" in err
    assert "or the router refused these credentials: check BOBMIMIC_ZENOH_USER" in err
