"""Every budget and tolerance of a certification, with its default, in one place.

Work budgets are counted in boxes and samples, never in seconds, so that the same problem,
settings and seed give the same certificate on any machine and under any load.  The one
setting in seconds, ``wall_clock_cap_s``, only ever stops a run (exit code 3); it never changes
what is certified.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from .errors import InputError

__all__ = ["Settings", "SMALL", "KAPPA2_E_FORMS"]

#: the forms of the inertia metric's kappa2 bounds (Settings.kappa2_E_form)
KAPPA2_E_FORMS = ("auto", "cholesky", "frame", "torque", "both")

#: the budgets of :meth:`Settings.small` (the paper's example: certified by the sharp theorem,
#: mu* = 0.105 s at eps = 0.1, against 0.42 s with the defaults)
SMALL = dict(samples=2000, matrix_samples=2000, kappa1_boxes=20_000, norm_boxes=20_000,
             kappa3_boxes=20_000, kappa2_boxes=20_000, K_samples=1000, K_boxes=1000,
             weight_samples=2000, random_plants=2, validation_runs=10, limit_steps=3,
             limit_runs=2)


@dataclass(frozen=True)
class Settings:
    """Budgets and tolerances of :func:`~dob_design.certify`.

    Attributes
    ----------
    seed : int
        Seed of every random choice (sampling, random validation plants).
    samples : int
        Random points for kappa2 (the matrix constants use at most ``matrix_samples``).
    matrix_samples : int
        Random points for kappa1, kappa3 and ||M^-1 M_bar||.
    kappa1_rtol, norm_rtol, kappa3_rtol, kappa2_rtol : float
        Target relative gap (certified - attained) / attained of each branch and bound.
    kappa1_boxes, norm_boxes, kappa3_boxes, kappa2_boxes : int
        Work budget of each branch and bound: the most boxes it evaluates before it stops
        short of its gap (the certificate then records the gap reached).
    theorem2_kappa2_boxes : int or None
        Work budget of Theorem 2's own kappa2 over Omega_l (the paper's theorem, the audited
        reference beside the design): at most this many boxes, so that the reference does not
        cost what the design costs; None: ``kappa2_boxes`` (the full audit, ``tune --audit``).
        The sharp theorem's constants always get the full budgets.
    K_rtol, K_boxes, K_samples : float, int or None, int
        Gap, work budget and samples of each K(rho) of the sharp theorem (one branch and bound
        per rho of its grid); K_boxes None: a tenth of kappa2_boxes (at least 1000). The gap
        0.02 costs nothing at the small rho (their searches converge in a few hundred boxes)
        and the larger rho spend their budget at any gap.
    weight, weight_samples : float or None, int
        Weight w of the sharp theorem's level set Omega_w = {e' P_e e + (w/2) ||eta~||^2 <= l_w};
        None: chosen on a grid of powers of two by the invariance test with kappa2_w sampled at
        ``weight_samples`` seeded points (then certified at the chosen w; the inertia-metric
        theorem samples its kappa2_E at a tenth of them).
    kappa2_starts, K_starts : int, int
        Local-optimiser (IPOPT) starts that polish the attained value of each kappa2 and each
        K(rho) branch and bound (the best sampled points).
    direct_boxes : int
        Work budget of the direct invariance test (the boundary branch and bound of the sharp
        and inertia-metric theorems) at each mu it tries.
    boundary_boxes, boundary_samples : int, int
        Work budget and seeded samples of the boundary-rate invariance test of the sharp
        theorem (:mod:`~dob_design.bounds.boundary_rate`: V_w' bounded on the boundary of
        Omega_w as a quadratic in eta~, one branch and bound over (t, e) at the chosen w, its
        gap ``kappa2_rtol``); 0 boxes: not run (the direct test and Young's inequality
        decide).
    lmi_boxes : int
        Work budget of the branch and bound behind Assumption 1 (bounds of M(q, theta)).
    metric_boxes : int
        Least work budget of lambda_min(M_bar) and of the inertia metric's frame over the joint
        angles Omega_E reaches (at least ``kappa3_boxes``; the UR5 example needs about 200,000
        boxes of its five joints).
    beta_rtol, beta_boxes : float, int
        Target gap (relative to the attained value) and work budget of beta, the rate of the
        inertia metric (its boxes cost about 1 ms on a six-joint arm; beta enters kappa2_E's
        torque form as beta ||eta*||_{M_bar}, the observer's rate only as mu beta / 2).
    torque_rate_rtol, torque_rate_boxes : float, int
        Target gap and work budget of the cap of ||A' D_Z A|| over the joint angles and rates
        the loop reaches (:mod:`dob_design.bounds.torque_rate`), which the torque form's drift
        takes for ||D|| wherever its own box bound is larger (on the UR5 example 20,000
        boxes of its five joints cost about 5 ms each).
    kappa2_E_form : str
        How kappa2_E and K_E(rho) are bounded (:mod:`dob_design.bounds.metric_cholesky`,
        :mod:`dob_design.bounds.metric_kappa2`, :mod:`dob_design.bounds.metric_torque`):
        ``cholesky`` (in the metric itself, through a symbolic Cholesky factor of M_bar(q)),
        ``frame`` (d/dt eta* in a constant frame of the metric, with solves by M and M_bar),
        ``torque`` (M_bar eta* = (M - M_bar) v + N - tau_d, no solve), ``both`` (frame and
        torque, the smaller certified value of each) or ``auto`` (up to three joints the
        Cholesky form for a search of at least 100,000 boxes, the frame form below and for a
        bound the Cholesky form leaves uncertified; torque above three joints: the pivots and
        the frame form's solves are enclosed on tiny boxes only on the six- and seven-joint
        arms, the torque form's split is looser on the paper's).
        The torque form runs two searches (drift and size), each with the whole budget.
    K_E_extend : bool
        Extend the inertia-metric theorem's rho grid of K_E(rho) above 2 rho_eps up to rho_1 of
        its invariant mu (:meth:`~dob_design.energy_evidence.EnergyEvidence.energy_grid`: the
        shrinking sets can then start at every mu the invariance test proves). Off by default:
        a design it decides is not re-checked by ``verify`` (which does not re-check the
        inertia-metric theorem). On the paper's example it raises that theorem's mu* from
        0.7279 to 0.9447, above the Euclidean 0.8219, for 11 more K_E searches (+19 s).
    kappa2_parts, kappa2_part_boxes : int, int
        Sub-domains each branch and bound is cut into (slabs of the period for kappa2 and
        K(rho), slabs of the starting grid of the joint angles for kappa1, ||M^-1 M_bar||,
        kappa3, Assumption 1's search and the inertia metric's lambda_min, frame and beta):
        the tasks an engine runs (:func:`~dob_design.bounds.parts.run_parts`); fewer when each
        would get a budget below ``kappa2_part_boxes`` boxes.
    sampled_runs, sampled_t_final, torque_boxes : int, float, int
        The implementation section (a problem that states a control rate or torque limits):
        sampled-data runs at the recommended mu and their length [s] (each restarts cvodes
        at every control sample, so they are few and short by default), and the work budget
        of the certified torque peak per joint (at most ``kappa2_boxes``).
    random_plants : int
        Seeded random plants simulated by the validation besides the box vertices.
    validation_runs : int
        Runs of the falsification campaign (:func:`~dob_design.falsify.campaign`) the
        validation adds: box vertices and random plants from states of the level set, at
        seeded time offsets (0: none).
    boundary_starts : int
        Validation runs from seeded states on the boundary of the level set (simplified DOB).
    max_bandwidth : float
        Largest observer bandwidth Gamma/mu* [rad/s] a design may need; above it the design is
        refused as not realisable.
    validation_max_steps : int
        cvodes step cap of one validation run; a run that needs more is reported as not
        validated, never waited on.
    limit_steps, limit_runs : int
        The simulated limit of the loop beside the certified mu* (simplified DOB, with the
        validation; :func:`~dob_design.validation.simulated_limit`): bisection steps on
        simulation and runs per mu (seeded worst-case plants and starts on the boundary of the
        level set); 0 steps or runs: not computed.  Evidence, never certified.
    wall_clock_cap_s : float or None
        Wall-clock safety cap of the whole run [s]; hitting it ends the run without a
        certificate.
    """

    seed: int = 0
    samples: int = 100_000
    matrix_samples: int = 50_000
    kappa1_rtol: float = 4e-3
    norm_rtol: float = 4e-3
    kappa3_rtol: float = 1e-3
    kappa2_rtol: float = 0.03
    kappa1_boxes: int = 1_000_000
    norm_boxes: int = 1_000_000
    kappa3_boxes: int = 1_000_000
    kappa2_boxes: int = 1_000_000
    theorem2_kappa2_boxes: int | None = 100_000
    K_rtol: float = 0.02
    K_boxes: int | None = None
    K_samples: int = 5_000
    weight: float | None = None
    weight_samples: int = 20_000
    kappa2_starts: int = 8
    K_starts: int = 2
    direct_boxes: int = 20_000
    boundary_boxes: int = 0
    boundary_samples: int = 20_000
    lmi_boxes: int = 400_000
    metric_boxes: int = 400_000
    beta_rtol: float = 1.0
    beta_boxes: int = 200_000
    torque_rate_rtol: float = 1.0
    torque_rate_boxes: int = 20_000
    kappa2_E_form: str = "auto"
    K_E_extend: bool = False
    kappa2_parts: int = 8
    kappa2_part_boxes: int = 125_000
    sampled_runs: int = 2
    sampled_t_final: float = 20.0
    torque_boxes: int = 100_000
    random_plants: int = 16
    validation_runs: int = 200
    boundary_starts: int = 8
    max_bandwidth: float = 1e7
    validation_max_steps: int = 200_000
    limit_steps: int = 6
    limit_runs: int = 8
    wall_clock_cap_s: float | None = 600.0

    def __post_init__(self):
        ints = {"seed": 0, "samples": 100, "matrix_samples": 100, "kappa1_boxes": 1,
                "norm_boxes": 1, "kappa3_boxes": 1, "kappa2_boxes": 1, "random_plants": 0,
                "K_samples": 100, "boundary_starts": 0, "weight_samples": 100,
                "kappa2_parts": 1, "kappa2_part_boxes": 1, "validation_runs": 0,
                "validation_max_steps": 100, "sampled_runs": 0, "torque_boxes": 1,
                "kappa2_starts": 1, "K_starts": 1, "direct_boxes": 1, "lmi_boxes": 1,
                "boundary_boxes": 0, "boundary_samples": 100,
                "metric_boxes": 1, "limit_steps": 0, "limit_runs": 0, "beta_boxes": 1,
                "torque_rate_boxes": 1}
        for name, least in ints.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < least:
                raise InputError(name, f"must be an integer >= {least}, got {v!r}")
        for name in ("K_boxes", "theorem2_kappa2_boxes"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise InputError(name, f"must be an integer >= 1 or None, got {v!r}")
        w = self.weight
        if w is not None and (isinstance(w, bool) or not isinstance(w, (int, float))
                              or not math.isfinite(w) or w <= 0):
            raise InputError("weight", f"must be a positive number or None, got {w!r}")
        for name in ("kappa1_rtol", "norm_rtol", "kappa3_rtol", "kappa2_rtol", "K_rtol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v < 1):
                raise InputError(name, f"must be a number in (0, 1), got {v!r}")
        for name in ("beta_rtol", "torque_rate_rtol"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and 0 < v < math.inf):
                raise InputError(name, f"must be a positive number, got {v!r}")
        if not (isinstance(self.max_bandwidth, (int, float)) and math.isfinite(self.max_bandwidth)
                and self.max_bandwidth > 0):
            raise InputError("max_bandwidth", f"must be a positive number of rad/s, got "
                             f"{self.max_bandwidth!r}")
        t = self.sampled_t_final
        if not (isinstance(t, (int, float)) and math.isfinite(t) and t > 0):
            raise InputError("sampled_t_final", f"must be a positive number of seconds, got "
                             f"{t!r}")
        if not isinstance(self.K_E_extend, bool):
            raise InputError("K_E_extend", f"must be true or false, got {self.K_E_extend!r}")
        if self.kappa2_E_form not in KAPPA2_E_FORMS:
            raise InputError("kappa2_E_form", f"must be one of {', '.join(KAPPA2_E_FORMS)}, "
                             f"got {self.kappa2_E_form!r}")
        cap = self.wall_clock_cap_s
        if cap is not None and not (isinstance(cap, (int, float)) and cap > 0):
            raise InputError("wall_clock_cap_s", f"must be a positive number of seconds or "
                             f"None, got {cap!r}")

    @classmethod
    def small(cls, **changes) -> "Settings":
        """The small preset: work budgets for a certificate of the paper's example in about
        15 s of CPU (every constant still certified, with looser enclosures than the defaults
        give), for examples, the notebooks' CI mode (``DOB_DESIGN_CI=1``) and tests;
        ``changes`` override single fields (validated like the constructor)."""
        return cls(**{**SMALL, **changes})

    def replace(self, **changes) -> "Settings":
        """A copy with some fields changed (validated like the constructor)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise InputError(sorted(unknown)[0], "is not a setting")
        return dataclasses.replace(self, **changes)

    @property
    def theorem2_kappa2_work(self) -> int:
        """The work budget of Theorem 2's own kappa2."""
        full = self.kappa2_boxes
        return full if self.theorem2_kappa2_boxes is None else min(full,
                                                                   self.theorem2_kappa2_boxes)

    @property
    def K_work(self) -> int:
        """The work budget of each K(rho)."""
        return self.K_boxes if self.K_boxes is not None else max(1000, self.kappa2_boxes // 10)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def text_fields(cls) -> frozenset:
        """Names of the settings that hold words (strings)."""
        return frozenset(f.name for f in dataclasses.fields(cls) if str(f.type) == "str")

    @classmethod
    def flag_fields(cls) -> frozenset:
        """Names of the settings that are switches (true or false)."""
        return frozenset(f.name for f in dataclasses.fields(cls) if str(f.type) == "bool")

    @classmethod
    def integer_fields(cls) -> frozenset:
        """Names of the settings that hold counts (integers)."""
        return frozenset(f.name for f in dataclasses.fields(cls) if str(f.type).startswith("int"))
