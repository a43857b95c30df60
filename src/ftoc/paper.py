"""Section IV of the paper as a scenario (Table 1 and Figures 3-7 build on it); Section V's
constants (its scenario is the shipped file ``paper_experiment.toml``)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Any, cast

from ftoc.config import Scenario, SimConfig
from ftoc.controllers import BC, FBCST, PPC, Proposed
from ftoc.funnel import Funnel
from ftoc.observers import NESO
from ftoc.plant import ActuatorFault, ForceProfile, Friction, MeasurementNoise, Plant
from ftoc.reference import Reference
from ftoc.robots import Arm3

#: Table 1 of the paper: RMS tracking error per joint, 0.1 to 30 s (unit not stated).
PAPER_TABLE1 = {
    "BC": (9.2e-2, 0.2142, 6.39e-2),
    "FBCST": (7.1e-3, 1.11e-2, 3.8e-3),
    "Proposed": (6e-4, 4e-4, 1.2e-4),
}

#: the NESO bandwidth the reproduction uses (the paper never gives it; docs/reproduction.md)
PAPER_GAMMA = 500.0
#: the controllers of Table 1, in the paper's order
CONTROLLERS = ("BC", "FBCST", "Proposed")
#: the end-effector force of Section IV starts here (s)
FORCE_ONSET = 15.0
#: the unknown payload (kg) the reproduction's true arm carries (docs/reproduction.md)
REPRO_PAYLOAD = 0.25


def paper_plant(noise: bool = False, noise_unit: str = "deg", true_robot=None,
                force_sign: float = 1.0) -> Plant:
    """The Section IV plant: friction, 100 N force from 15 s, 80 % efficiency, 2000 N.m limit."""
    return Plant(
        robot=true_robot if true_robot is not None else Arm3(),
        friction=Friction(b=5.0, c=5.0, psi=50.0),
        force=ForceProfile.step((0.0, 0.0, 100.0), start=FORCE_ONSET, sign=force_sign),
        fault=ActuatorFault(factor=0.8, onset=0.0),
        saturation=2000.0,
        noise=MeasurementNoise(power=57e-8 if noise else 0.0, hold=0.1, seed=1,
                               unit=noise_unit),
    )


def paper_controller(name: str, gamma: float = PAPER_GAMMA, n: int = 3):
    """The paper's gains for ``"BC"``, ``"FBCST"`` or ``"Proposed"``.

    The paper's per-joint gains (K1, K10, K11 = c diag(3, 5, 4)) belong to its 3-DOF arm; for
    a robot with ``n != 3`` joints they are replaced by their joint-1 value on every joint
    (K1 = 45, K10 = 15, K11 = 30), the other gains being uniform already.
    """
    if name == "BC":
        bc = BC()
        return bc if n == 3 else replace(bc, K1=cast(Sequence, bc.K1)[0])
    if name in ("FBCST", "Proposed"):
        c = FBCST() if name == "FBCST" else Proposed(observer=NESO(gamma=gamma, eps=2.8,
                                                                   lam=0.91))
        return c if n == 3 else replace(c, K10=cast(Sequence, c.K10)[0],
                                        K11=cast(Sequence, c.K11)[0])
    if name == "PPC":  # not in the paper: Bechlioulis and Rovithakis (2014), its defaults
        return PPC()
    raise ValueError(f"unknown controller {name!r}: expected BC, FBCST, Proposed or PPC")


def paper_scenario(controller: str = "Proposed", *, noise: bool = False, noise_unit: str = "deg",
                   true_robot=None, sim: SimConfig | None = None, gamma: float = PAPER_GAMMA,
                   force_sign: float = 1.0) -> Scenario:
    """The Section IV scenario with one of the three controllers.

    By default the true arm equals the nominal one and the noise is off (the foundation's
    acceptance setting); :func:`reproduction_scenario` gives the reproduction's defaults.
    """
    return Scenario(
        name="paper_sim",
        robot=Arm3(),
        plant=paper_plant(noise=noise, noise_unit=noise_unit, true_robot=true_robot,
                          force_sign=force_sign),
        reference=Reference.paper(0.5),
        funnel=Funnel.paper(),
        controller=paper_controller(controller, gamma=gamma),
        q0=tuple(math.radians(x) for x in (0.0, 22.9, 28.6)),
        qd0=(0.0, 0.0, 0.0),
        sim=sim if sim is not None else SimConfig(duration=30.0, dt=1e-4),
    )


def reproduction_scenario(controller: str = "Proposed", **overrides) -> Scenario:
    """The scenario ``ftoc reproduce`` runs: Section IV with every open decision taken.

    Noise on, read in degrees (sigma = 4.2e-5 rad); the true arm carries an unknown
    ``REPRO_PAYLOAD`` kg payload at the end effector; NESO bandwidth ``PAPER_GAMMA``;
    continuous-time controller, RK4 at 0.1 ms.  Keyword arguments override
    :func:`paper_scenario`'s.  See ``docs/reproduction.md`` for the measurements behind each.
    """
    kw: dict[str, Any] = dict(noise=True, noise_unit="deg",
                              true_robot=Arm3(payload=REPRO_PAYLOAD), gamma=PAPER_GAMMA)
    kw.update(overrides)
    # the name of scenarios/paper_reproduction.toml, which titles its runs and figures
    return paper_scenario(controller, **kw).with_(name="paper_reproduction")


#: Section V (the hydraulic bench): the shipped scenario, the controllers it compares, the
#: steady-state error the paper reports for the proposed controller (deg) and the window over
#: which ftoc measures it: the last full period of the 0.5 Hz references
EXPERIMENT_SCENARIO = "paper_experiment"
#: the same bench with the inner force loop (the controller's command a torque)
EXPERIMENT_FORCE_LOOP_SCENARIO = "paper_experiment_force_loop"
EXPERIMENT_CONTROLLERS = ("BC", "Proposed")
#: BC's gains on each bench (the proposed controller's are in the scenario files), chosen by
#: the rule of docs/digital.md ("Gains for the benches")
EXPERIMENT_BC = {
    EXPERIMENT_SCENARIO: BC(),  # the rule finds no gains with a decaying loop: Section IV's
    EXPERIMENT_FORCE_LOOP_SCENARIO: BC(K1=(102.58, 114.66, 160.10), K2=(21.603, 24.145, 8.869)),
}
PAPER_STEADY_STATE_DEG = 1.9
STEADY_WINDOW_S = 2.0
