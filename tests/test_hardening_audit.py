"""The hardening audit script (tests/hardening_audit.py) kept working: its runner classifies what
it is built to catch, and a sample of its argument sweep passes on this code (the whole audit,
``python tests/hardening_audit.py``, takes minutes and is run by hand; its last figures are in
docs/development.md)."""

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

import hardening_audit  # noqa: E402


def test_the_runner_tells_each_outcome_apart(tmp_path):
    runner = hardening_audit.CaseRunner("runner_check_cases", {"folder": str(tmp_path)}, timeout=20.0)
    names = ["ok", "refused", "refused-unnamed", "other-error", "silent", "hang", "crash", "ok after a crash"]
    outcomes = [r["outcome"] for r in runner.run(names)]
    assert outcomes == ["ok", "refused", "refused-unnamed", "other-error", "silent", "hang", "crash", "ok"]


@pytest.fixture(scope="module")
def context(tmp_path_factory):
    folder = tmp_path_factory.mktemp("audit")
    paths = hardening_audit.loader_mutants.base_files(str(folder))
    return {**paths, "folder": str(folder)}


def test_a_sample_of_the_argument_sweep_passes(context):
    names = hardening_audit._case_names("argument_cases", context)
    assert len(names) > 700  # every keyword of every call times every hostile value, and the named cases
    results = hardening_audit.CaseRunner("argument_cases", context, timeout=60.0).run(names[::12])
    failed = [r for r in results if r["outcome"] not in hardening_audit.PASS]
    assert not failed, failed
