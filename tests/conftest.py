"""Shared fixtures: the paper's example, seeded RNG, reference-problem factories."""

import os
import sys

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
sys.path.insert(0, os.path.dirname(__file__))  # tests/reference_numpy.py

#: The test files that take longest (measured with --durations on 2 cores), longest first. The
#: suite runs a file per process at a time (--dist loadfile), handed out in collection order:
#: starting with the longest keeps the two processes busy to the end instead of leaving one
#: alone with the last long file. The order changes no result.
LONG_FILES = ("test_problem_file.py", "test_report.py", "test_sharp.py", "test_cli.py",
              "test_verify.py", "test_kappa2.py", "test_reproducibility.py", "test_engine.py",
              "test_energy.py", "test_theorems.py", "test_export.py", "test_report_browser.py",
              "test_api.py", "test_peak_gains.py", "test_theorem1.py", "test_invariance.py",
              "test_implementation.py", "test_observer_start_and_validation.py",
              "test_constants.py", "test_joint_ranges.py", "test_notebooks.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONG_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: file order kept


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def paper_model():
    from dob_design.model import paper_two_link

    return paper_two_link()


@pytest.fixture(scope="session")
def paper():
    from dob_design.problem import paper_problem

    return paper_problem()


def computed_once(tmp_path_factory, name: str, compute):
    """``compute()`` once per test run, shared by both processes of the suite: the first to ask
    computes it under a file lock and pickles it (numpy scalars and tuples kept as returned)
    in pytest's base temporary directory, which the processes share; the other loads it."""
    import fcntl
    import pickle

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # each process has its own base directory below the shared one
    path = root / f"{name}.pickle"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            return pickle.loads(path.read_bytes())
        value = compute()
        path.with_suffix(".tmp").write_bytes(pickle.dumps(value))
        path.with_suffix(".tmp").replace(path)
        return value


@pytest.fixture(scope="session")
def fresh_certificate(tmp_path_factory):
    """A certificate of the paper's example as certify(...).to_json() writes it now (the run
    behind tests/data/example_certificate.json: small work budgets, a few seconds), shared by
    every test that needs a real one, computed once for both processes."""
    from make_example_certificate import example_certificate

    return computed_once(tmp_path_factory, "fresh_certificate", example_certificate)
