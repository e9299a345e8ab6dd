"""The thread policy (``bunraku.threads``): the count from the cores and the override,
the variables it adds, and the CLI applying it to its own process only."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from bunraku import threads
from bunraku.errors import UserError

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("value, want", [(None, None), ("", None), ("auto", None), (" AUTO ", None),
                                         ("0", 0), ("1", 1), (" 3 ", 3)])
def test_override_parses(value, want):
    assert threads.parse_override(value) == want


@pytest.mark.parametrize("value", ["x", "-1", "1.5", "two"])
def test_a_bad_override_is_a_user_error(value):
    with pytest.raises(UserError, match="BUNRAKU_THREADS"):
        threads.parse_override(value)


def test_the_count_is_the_cores_unless_overridden():
    assert threads.choose(2) == 2 and threads.choose(16) == 16 and threads.choose(0) == 1
    assert threads.choose(2, override=1) == 1 and threads.choose(2, override=4) == 4
    assert threads.available_cores() >= 1
    if hasattr(os, "sched_getaffinity"):
        assert threads.available_cores() == len(os.sched_getaffinity(0))


def test_plan_adds_counts_and_passive_waiting_but_keeps_the_users_variables():
    n, add = threads.plan({}, 2)
    assert n == 2
    assert {k: add[k] for k in threads.COUNT_VARS} == dict.fromkeys(threads.COUNT_VARS, "2")
    assert add["OMP_WAIT_POLICY"] == "PASSIVE" and add["KMP_BLOCKTIME"] == "0"
    n, add = threads.plan({"OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "ACTIVE"}, 2)
    assert n == 2 and "OMP_NUM_THREADS" not in add and "OMP_WAIT_POLICY" not in add
    assert add["OPENCV_FOR_THREADS_NUM"] == "2"
    assert threads.plan({"BUNRAKU_THREADS": "1"}, 8) == (1, dict.fromkeys(threads.COUNT_VARS, "1") | threads.WAIT_VARS)
    assert threads.plan({"BUNRAKU_THREADS": "0"}, 8) == (0, {})  # the libraries' own defaults


def _cli(env: dict[str, str]) -> subprocess.CompletedProcess:
    """``bunraku info`` on a missing bundle through ``main()`` (the process's own command
    line), printing what the policy left in the environment and which libraries loaded."""
    code = ("import os, sys; from bunraku import cli; sys.argv = ['bunraku', 'info', 'no-such.bunraku']; "
            "rc = cli.main(); print(rc, os.environ.get('OMP_NUM_THREADS'), os.environ.get('OMP_WAIT_POLICY'))")
    clean = {k: v for k, v in os.environ.items() if k not in threads.COUNT_VARS + tuple(threads.WAIT_VARS)
             and k != threads.ENV}
    return subprocess.run([sys.executable, "-c", code], env=clean | env, capture_output=True, text=True,
                          cwd=REPO, timeout=120)


def test_the_cli_applies_the_policy_to_its_own_process():
    r = _cli({})
    rc, count, wait = r.stdout.split()
    assert rc == "2" and count == str(threads.available_cores()) and wait == "PASSIVE"
    assert _cli({"BUNRAKU_THREADS": "1"}).stdout.split()[1:] == ["1", "PASSIVE"]
    assert _cli({"BUNRAKU_THREADS": "0"}).stdout.split()[1:] == ["None", "None"]
    bad = _cli({"BUNRAKU_THREADS": "many"})
    assert bad.stdout.split()[0] == "2" and "BUNRAKU_THREADS=many" in bad.stderr


def test_a_caller_of_main_keeps_its_threads(monkeypatch):
    from bunraku import cli

    for k in threads.COUNT_VARS + tuple(threads.WAIT_VARS):
        monkeypatch.delenv(k, raising=False)
    assert cli.main(["info", "no-such.bunraku"]) == 2
    assert not any(k in os.environ for k in threads.COUNT_VARS + tuple(threads.WAIT_VARS))
