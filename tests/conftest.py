"""Shared fixtures: the paper's example, seeded RNG, reference-problem factories."""

import os
import sys

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
if os.environ.get("PYTEST_XDIST_WORKER"):
    # The suite's processes (-n 2) fill the cores: each computes its tests' tasks in itself, on
    # one thread. Forked engine processes and per-box threads beside them only add fork, pool
    # and contention costs (measured on 2 cores: 6 min 2 s of suite, 11 min 16 s of CPU,
    # against 4 min 14 s and 7 min 47 s). The certificate is the same for any number of either
    # (tests/test_reproducibility.py runs the shared tune again with two of each); the tests of
    # the forked engine and of the thread pool set their counts themselves.
    os.environ.setdefault("DOB_DESIGN_PROCESSES", "1")
    os.environ.setdefault("DOB_DESIGN_THREADS", "1")
sys.path.insert(0, os.path.dirname(__file__))  # tests/reference_numpy.py

#: The test files that take longest (CPU time measured file by file with -n 0), longest first.
#: The suite runs a file per process at a time (--dist loadfile), handed out in collection order
#: (--no-loadscope-reorder: xdist would otherwise hand out the files with most tests first):
#: starting with the longest keeps the two processes busy to the end instead of leaving one
#: alone with the last long file. test_cli.py comes second: its tune test computes the shared
#: tune (:func:`paper_tune`) while the other process runs the notebooks, before the files that
#: read it. The order changes no result.
LONG_FILES = ("test_notebooks.py", "test_cli.py", "test_problem_file.py", "test_report.py",
              "test_verify.py", "test_reproducibility.py", "test_direction.py", "test_energy.py",
              "test_inertia_ratio.py", "test_kappa2.py", "test_sharp.py", "test_engine.py",
              "test_theorems.py", "test_api.py", "test_implementation.py", "test_export.py",
              "test_report_browser.py", "test_kappa2_wide.py", "test_architecture.py",
              "test_falsify.py", "test_theorem1.py", "test_peak_gains.py", "test_invariance.py",
              "test_observer_start_and_validation.py", "test_constants.py",
              "test_joint_ranges.py")


#: Tests measured at more than about two seconds on 2 idle cores (--durations), or that need a
#: module fixture that long, by file: marked ``slow`` here as well as where a test file says so
#: itself. ``pytest -m "not slow"`` leaves them out while editing; CI runs every test.
SLOW_TESTS = {
    "test_api.py": {"test_readme_example_runs_as_written"},
    "test_metric_cholesky.py": {
        "test_the_cholesky_form_certifies_kappa2_E_above_dense_samples_and_below_the_frame"},
    "test_energy.py": {"test_scales_of_every_part_make_the_physical_bound_exact",
                       "test_energy_design_arithmetic",
                       "test_omega_E_invariance_holds_on_the_exact_vector_field",
                       "test_the_certificate_names_the_metric_that_decided",
                       "test_the_inertia_metric_certifies_a_box_the_euclidean_metric_cannot"},
    "test_engine.py": {"test_local_cluster_engine",
                       "test_certificate_is_identical_in_process_and_on_a_real_two_worker_cluster",
                       "test_weighted_kappa2_is_identical_on_the_cluster",
                       "test_campaign_is_identical_in_process_and_on_the_cluster",
                       "test_the_wall_clock_cap_stops_tasks_on_the_workers"},
    "test_export.py": {"test_check_compares_c_and_python", "test_check_fails_on_a_changed_step",
                       "test_export_command_check_leaves_the_cwd_alone"},
    "test_invariance.py": {"test_proved_mu_is_negative_on_the_boundary_and_tight"},
    "test_joint_ranges.py": {"test_narrow_range_changes_the_constants"},
    "test_kappa2.py": {"test_certified_dominates_fresh_points",
                       "test_deterministic_across_thread_counts",
                       "test_reduced_problem_numpy_fallback", "test_centred_form_fallback_is_sound",
                       "test_broken_bound_is_caught"},
    "test_notebooks.py": {"test_notebook_executes"},
    "test_observer_start_and_validation.py": {
        "test_validation_subsets_a_large_box_with_both_corners"},
    "test_peak_gains.py": {"test_coupled_gains_bound_an_independent_quadrature"},
    "test_report.py": {"test_a_fresh_certificate_follows_the_schema",
                       "test_engine_variants",
                       "test_failed_validation_says_so_on_page_one",
                       "test_full_form_and_other_model",
                       "test_inertia_metric_not_certified_says_why",
                       "test_inertia_metric_that_did_not_apply",
                       "test_kappa2_E_torque_form_and_both",
                       "test_not_certified_says_so_first", "test_not_realisable_status"},
    "test_report_browser.py": {"test_report_renders_in_chromium"},
    "test_sharp.py": {"test_sharp_design_beats_theorem2_and_holds_in_simulation",
                      "test_a_wrong_constant_is_caught_by_the_simulation",
                      "test_invariance_of_omega_w_holds_pointwise_on_the_loop",
                      "test_constants_read_back_from_the_json_give_the_same_design",
                      "test_settling_time_holds_in_simulation"},
    "test_theorems.py": {"test_theorem2_reference_budget_never_reaches_the_sharp_constants"},
    "test_verify.py": {"test_verify_confirms_kappa2_and_the_chain",
                       "test_partial_check_passes_and_says_so", "test_lowered_kappa2_is_refuted",
                       "test_raised_mu_star_is_refuted", "test_a_removed_leaf_is_refuted",
                       "test_cli_exit_codes", "test_wall_clock_cap_exits_3",
                       "test_proof_file_round_trip"},
}


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONG_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: file order kept
    for item in items:
        if item.originalname in SLOW_TESTS.get(item.path.name, ()):
            item.add_marker(pytest.mark.slow)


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


def shared_dir(tmp_path_factory):
    """pytest's base temporary directory of this run, the same for both processes of the
    suite (each process has its own base directory below it)."""
    root = tmp_path_factory.getbasetemp()
    return root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root


def computed_once(tmp_path_factory, name: str, compute):
    """``compute()`` once per test run, shared by both processes of the suite: the first to ask
    computes it under a file lock and pickles it (numpy scalars and tuples kept as returned)
    in pytest's base temporary directory, which the processes share; the other loads it."""
    import fcntl
    import pickle

    root = shared_dir(tmp_path_factory)
    path = root / f"{name}.pickle"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            return pickle.loads(path.read_bytes())
        value = compute()
        path.with_suffix(".tmp").write_bytes(pickle.dumps(value))
        path.with_suffix(".tmp").replace(path)
        return value


#: The budgets of the shared tune (:func:`paper_tune`) beyond its command-line options, in the
#: [settings] of the paper's problem file: those of tests/test_sharp.py's certificate of the
#: paper's example (a few seconds; one IPOPT start per kappa2 search gives the same mu* and eps
#: as the default starts), and a small implementation section.
PAPER_TUNE_SETTINGS = dict(matrix_samples=3000, kappa1_boxes=20_000, norm_boxes=20_000,
                           K_boxes=2000, K_samples=3000, kappa2_starts=1, K_starts=1,
                           weight_samples=2000, limit_steps=3, limit_runs=2,
                           torque_boxes=20_000, sampled_t_final=10.0)
#: Its command line: the paper's eps = 0.1, a validation at mu* and at the paper's mu = 1e-3.
PAPER_TUNE_ARGS = ["--kappa2-boxes", "40000", "--samples", "3000", "--random-plants", "2",
                   "--validation-runs", "10", "--mu", "1e-3"]


def paper_problem_file(path, **settings):
    """Write the paper's problem file (``dob-design init``) with these [settings] (a key of
    the template's [settings] takes the new value in its line, the others are added)."""
    import re

    from dob_design.problem_file import default_toml

    head, rest = default_toml().split("\n[settings]\n", 1)
    block, tail = rest.split("\n[", 1)
    block = block.rstrip("\n")
    for key, value in settings.items():
        block, found = re.subn(rf"^{key} = [^#\n]*", f"{key} = {value!r}  ", block,
                               flags=re.M)
        if not found:
            block += f"\n{key} = {value!r}"
    path.write_text(f"{head}\n[settings]\n{block}\n\n[{tail}", encoding="utf-8")
    return path


def _paper_tune(out):
    """``dob-design tune`` of the paper's example in this process (exit code, stdout, stderr,
    the command line, the certificate as written and the directory ``out`` of its files)."""
    import contextlib
    import io
    import json

    from dob_design.cli import main

    out.mkdir(parents=True, exist_ok=True)
    problem = paper_problem_file(out / "paper.toml", **PAPER_TUNE_SETTINGS)
    args = ["tune", "--problem", str(problem), *PAPER_TUNE_ARGS, "--json", str(out / "cert.json")]
    stdout, stderr, argv = io.StringIO(), io.StringIO(), sys.argv
    sys.argv = ["dob-design", *args]  # the command the certificate records
    try:
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            code = main(args)
    finally:
        sys.argv = argv
    cert = (json.loads((out / "cert.json").read_text(encoding="utf-8"))
            if (out / "cert.json").exists() else None)
    return {"code": code, "out": stdout.getvalue(), "err": stderr.getvalue(), "args": args,
            "certificate": cert, "dir": out}


@pytest.fixture(scope="session")
def paper_tune(tmp_path_factory):
    """One ``dob-design tune`` of the paper's example with small work budgets (a few seconds,
    with its validation, implementation section and proof file), run once for both
    processes of the suite: read by the CLI's tests, the sharp theorem's end-to-end tests, the
    reproducibility test (which runs its command again) and the schema check of a fresh
    certificate."""
    root = shared_dir(tmp_path_factory)
    return computed_once(tmp_path_factory, "paper_tune", lambda: _paper_tune(root / "paper_tune"))


@pytest.fixture(scope="session")
def fresh_certificate(paper_tune):
    """A certificate of the paper's example as the current code writes it (the shared tune's),
    for the tests that need a real one."""
    assert paper_tune["code"] == 0, paper_tune["err"]
    return paper_tune["certificate"]
