"""Shared fixtures: the paper's example, seeded RNG, reference-problem factories."""

import os
import sys

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
sys.path.insert(0, os.path.dirname(__file__))  # tests/reference_numpy.py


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


@pytest.fixture(scope="session")
def fresh_certificate():
    """A certificate of the paper's example as certify(...).to_json() writes it now (the run
    behind tests/data/example_certificate.json: small work budgets, a few seconds), shared by
    every test that needs a real one."""
    from make_example_certificate import example_certificate

    return example_certificate()
