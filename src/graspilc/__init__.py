"""graspilc: learn to hold a grasping force with a cable-driven robotic hand.

Identify the finger's servo-to-force dynamics (``graspilc.sysid``), design a
Youla-parameterized feedback controller and its learning filter from one target
closed loop (``graspilc.youla``), and learn a feedforward from grasp to grasp
(``graspilc.ilc``) on a simulated or real hand (``graspilc.hands``).

Every name of :data:`__all__` is importable from here (``from graspilc import design``)
and every submodule is an attribute (``graspilc.youla``). Both are imported on first
use, so ``import graspilc`` stays cheap (no SciPy, MuJoCo or matplotlib until needed), and so
is ``__version__`` (``importlib.metadata`` alone costs about 30 ms to import).
The guide is ``docs/api.md``.
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import Any

__version__: str  # resolved by __getattr__ on first use, from the installed package

_EXPORTS: dict[str, str] = {
    # identification
    "ArxModel": "graspilc.sysid",
    "RecursiveLeastSquares": "graspilc.sysid",
    "fit_arx": "graspilc.sysid",
    "fit_arx_delay": "graspilc.sysid",
    "load_csv": "graspilc.sysid",
    "GraspLog": "graspilc.sysid",
    # transfer functions
    "make_tf": "graspilc.lti",
    "lifted": "graspilc.lti",
    "freq_response": "graspilc.lti",
    "DiscreteFilter": "graspilc.lti",
    # design
    "Design": "graspilc.youla",
    "design": "graspilc.youla",
    "target_from_poles": "graspilc.youla",
    "margins": "graspilc.youla",
    "reduce_controller": "graspilc.youla",
    "LearningDesign": "graspilc.tuning",
    "design_learning": "graspilc.tuning",
    # learning laws and their analysis
    "Law": "graspilc.ilc",
    "LearningLaw": "graspilc.ilc",
    "PTypeLaw": "graspilc.ilc",
    "NormOptimalLaw": "graspilc.ilc",
    "NoLearning": "graspilc.ilc",
    "make_law": "graspilc.ilc",
    "lowpass": "graspilc.ilc",
    "closed_loop": "graspilc.convergence",
    "ConvergenceAnalysis": "graspilc.convergence",
    "analyze": "graspilc.convergence",
    "Prediction": "graspilc.convergence",
    "predict": "graspilc.convergence",
    "DivergenceGuard": "graspilc.divergence",
    # Monte Carlo studies
    "StudyResult": "graspilc.studies",
    "monte_carlo": "graspilc.studies",
    "model_hand_check": "graspilc.studies",
    "study": "graspilc.studies",
    # hands and their objects
    "FINGERS": "graspilc.objects",
    "SAMPLE_PERIOD_S": "graspilc.objects",
    "Fault": "graspilc.hands.base",
    "Hand": "graspilc.hands.base",
    "Reading": "graspilc.hands.base",
    "SafetyLimits": "graspilc.hands.base",
    "LtiHand": "graspilc.hands.lti",
    "LtiHandBatch": "graspilc.hands.lti",
    "MujocoHand": "graspilc.hands.mujoco",
    "SerialHand": "graspilc.hands.serial",
    "OBJECTS": "graspilc.objects",
    "ObjectSpec": "graspilc.objects",
    "object_spec": "graspilc.objects",
    # grasps
    "TrialLog": "graspilc.loop",
    "force_reference": "graspilc.objects",
    "run_trial": "graspilc.loop",
    "identification_grasp": "graspilc.loop",
    # campaigns and their store
    "CampaignConfig": "graspilc.config",
    "make_config": "graspilc.config",
    "load_config": "graspilc.config",
    "start": "graspilc.campaign",
    "resume": "graspilc.campaign",
    "summary": "graspilc.campaign",
    "Store": "graspilc.store.writes",
    "DEFAULT_STORE_PATH": "graspilc.store.writes",
    # errors
    "GraspilcError": "graspilc.errors",
    "DataError": "graspilc.errors",
    "IdentificationError": "graspilc.errors",
    "DesignError": "graspilc.errors",
    "ConfigError": "graspilc.errors",
    "ConvergenceError": "graspilc.errors",
    "HandError": "graspilc.errors",
    "ProtocolError": "graspilc.errors",
    "StoreError": "graspilc.errors",
    "PoolError": "graspilc.errors",
}
"""Where each public name lives: imported from there on first use."""

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    """Import a public name or a submodule on first use (PEP 562)."""
    value: Any
    if name == "__version__":
        value = _installed_version()
    elif name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
    elif not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}"):
        value = importlib.import_module(f"{__name__}.{name}")
    else:
        raise AttributeError(
            f"module 'graspilc' has no attribute {name!r}; the public names are listed in "
            "graspilc.__all__ and the submodules in docs/api.md"
        )
    globals()[name] = value
    return value


def _installed_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("graspilc")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "0+unknown"


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
