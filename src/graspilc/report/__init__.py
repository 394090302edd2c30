"""Reports of stored work: a campaign's figures and page, comparisons, tolerance studies.

:func:`write_report` writes a campaign's figures (PNG, SVG, JSON data) and its HTML page
(:mod:`~graspilc.report.page`), drawn from the records :mod:`~graspilc.report.data`
collects by the design figures (:mod:`~graspilc.report.design_figures`) and the learning
figures (:mod:`~graspilc.report.learning_figures`). :func:`write_comparison` puts several
campaigns on shared axes (:mod:`~graspilc.report.compare`); :func:`write_study_report`
draws a tolerance study (:mod:`~graspilc.report.study`). Every figure keeps the data it
draws (:mod:`~graspilc.report.plotting`); the pages share their tables
(:mod:`~graspilc.report.tables`).

The names are imported on first use, so importing this package (or
:mod:`~graspilc.report.tables` alone) loads no matplotlib.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from graspilc.report.compare import write_comparison
    from graspilc.report.page import FIGURE_KINDS, FIGURE_MAKERS, write_report
    from graspilc.report.study import write_study_report

_EXPORTS: dict[str, str] = {
    "FIGURE_KINDS": "graspilc.report.page",
    "FIGURE_MAKERS": "graspilc.report.page",
    "write_report": "graspilc.report.page",
    "write_comparison": "graspilc.report.compare",
    "write_study_report": "graspilc.report.study",
}
"""Where each name of the package lives: imported from there on first use."""

__all__ = [
    "FIGURE_KINDS",
    "FIGURE_MAKERS",
    "write_report",
    "write_comparison",
    "write_study_report",
]


def __getattr__(name: str) -> Any:
    """Import a name of :data:`__all__` on first use (PEP 562)."""
    if name not in _EXPORTS:
        raise AttributeError(
            f"module 'graspilc.report' has no attribute {name!r}; its names are "
            f"{', '.join(__all__)}, and its modules page, data, design_figures, "
            "learning_figures, plotting, tables, compare and study"
        )
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
