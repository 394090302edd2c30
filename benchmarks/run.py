"""graspilc benchmarks: speed, learning quality against baselines, robustness, in one run.

Run ``.venv/bin/python benchmarks/run.py`` (about 10-15 minutes on 2 cores) or
``benchmarks/run.py --quick`` (under 2 minutes, smaller counts, every section). Writes
``<out>/results.json`` (every number), ``<out>/figures/*.png`` (one figure per section)
and the tables in markdown: between the markers of ``<out>/README.md`` when it has them,
else to ``<out>/summary.md``. ``--out`` defaults to this folder; ``--compare OLD.json``
prints the numbers that moved by more than 10 % against an earlier run.

Sections, one file each (each runnable on its own: ``benchmarks/bench_<name>.py``, the
same as ``run.py --only <name>``)
-------------------------------------------------------------------------------------
1. speed (``bench_speed.py``): real-time factors (MuJoCo grasp with one and five
   fingers, a full default campaign through :func:`graspilc.campaign.start`, the
   model-based hand one sample at a time and vectorized), host time of one controller
   step, peak memory.
2. learning (``bench_learning.py``): the paper's law, P-type, norm-optimal and no
   learning, each tuned on a small grid with separate seeds, then run as campaigns on the
   three MuJoCo objects with the same seeds and noise; numbers read back from the store.
3. robustness (``bench_robustness.py``): true plant gain and pole radius swept on the
   model-based hand, predicted (:func:`graspilc.convergence.analyze`) against measured
   contraction, for several D and γ.
4. floor (``bench_floor.py``): the achievable floor where the learning is measured,
   before and after, and each law of section 2 against it.
5. scaling (``bench_scaling.py``, only with ``--scaling`` or ``--only scaling``): worker
   processes, a Dask cluster, the physics-only ratio, solver settings.

``--only NAME ...`` runs the sections named; the other sections of the results already
in ``<out>`` (of a run with the same plan) are kept, and the tables say from which run.

A measurement, not a test: nothing here asserts on a number.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import math
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import control  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import bench_floor  # noqa: E402
import bench_learning  # noqa: E402
import bench_robustness  # noqa: E402
import bench_scaling  # noqa: E402
import bench_speed  # noqa: E402
from common import FULL, QUICK, Plan, maxrss_mib  # noqa: E402

MARK_START, MARK_END = "<!-- results:start -->", "<!-- results:end -->"


@dataclass(frozen=True)
class Section:
    """One section of a run: what measures it, what writes its tables and its figure."""

    number: int
    name: str
    measure: Callable[[Plan, dict[str, Any]], dict[str, Any]]
    """``(plan, results of the sections before it) -> its results``."""
    markdown: Callable[[dict[str, Any]], list[str]]
    """``(results of the run) -> its tables, in markdown lines``."""
    figure: Callable[[dict[str, Any], Path], None] | None = None
    """``(its results, path)``: draws its figure."""
    figure_name: str = ""


SECTIONS = (
    Section(1, "speed", bench_speed.section, bench_speed.markdown, bench_speed.figure,
            bench_speed.FIGURE),
    Section(2, "learning", bench_learning.section, bench_learning.markdown,
            bench_learning.figure, bench_learning.FIGURE),
    Section(3, "robustness", bench_robustness.section, bench_robustness.markdown,
            bench_robustness.figure, bench_robustness.FIGURE),
    Section(4, "floor", bench_floor.section, bench_floor.markdown),
    Section(5, "scaling", bench_scaling.section, bench_scaling.markdown),
)
DEFAULT = ("speed", "learning", "robustness", "floor")
"""The sections of a plain run (``--scaling`` adds section 5)."""


def finite(x: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {str(k): finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite(v) for v in x]
    if isinstance(x, np.ndarray):
        return finite(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def machine() -> dict[str, Any]:
    """Where and with what the numbers were measured."""
    model = platform.processor() or "unknown"
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    commit, dirty = "unknown", []
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True,
            cwd=HERE,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "src"], capture_output=True, text=True,
            check=True, cwd=HERE,
        ).stdout.split("\n")
    import hashlib
    import os

    from graspilc.hands.mujoco import model_path

    load = os.getloadavg()
    model_sha = hashlib.sha256(model_path().read_bytes()).hexdigest()[:12]
    return {
        "cpu_model": model,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "control": control.__version__,
        "mujoco": mujoco.__version__,
        "matplotlib": matplotlib.__version__,
        "platform": platform.platform(),
        "date_utc": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M"),
        "git_commit": commit,
        "src_changes_not_committed": [d.strip() for d in dirty if d.strip()],
        "mujoco_model_sha256_12": model_sha,
        "load_average_at_start": list(load),
    }


def recorded(out: Path, plan: Plan) -> dict[str, Any]:
    """The results already in ``out`` when they come from a run with the same plan, else {}."""
    path = out / "results.json"
    with contextlib.suppress(OSError, ValueError):
        old = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(old, dict) and old.get("plan") == plan.name:
            return old
    return {}


def markdown(results: dict[str, Any]) -> str:
    """The tables of a run, in markdown: a line on the machine, then every section's."""
    m = results["machine"]
    kept = results.get("kept_from")
    lines = [
        f"Run `{results['plan']}` on {m['date_utc']} UTC, {m['cpu_model']}, {m['cores']} cores, "
        f"Python {m['python']}, numpy {m['numpy']}, mujoco {m['mujoco']}, scipy {m['scipy']}, "
        f"control {m['control']}; graspilc at {m['git_commit']}, MuJoCo model sha256 "
        f"{m['mujoco_model_sha256_12']}…"
        + (f" with uncommitted changes in {', '.join(m['src_changes_not_committed'])}"
           if m["src_changes_not_committed"] else "")
        + f". Load average at start {', '.join(f'{v:.2f}' for v in m['load_average_at_start'])};"
        f" total wall time {results['total_wall_s']:.0f} s."
        + (f" Sections {', '.join(kept['sections'])} kept from the run of {kept['date_utc']}"
           f" UTC at {kept['git_commit']}." if kept else ""),
        "",
    ]
    present = [s for s in SECTIONS if s.name in results]
    drawn = [s for s in present if s.figure is not None]
    for s in present:
        lines += s.markdown(results)
        if drawn and s is drawn[-1]:
            lines += ["", "Figures: " + ", ".join(f"`figures/{d.figure_name}`" for d in drawn)
                      + "."]
    return "\n".join(lines) + "\n"


def write_markdown(out: Path, text: str) -> Path:
    """Into ``out/README.md`` between the markers if it has them, else ``out/summary.md``."""
    readme = out / "README.md"
    if readme.exists():
        old = readme.read_text(encoding="utf-8")
        if MARK_START in old and MARK_END in old:
            head, rest = old.split(MARK_START, 1)
            _, tail = rest.split(MARK_END, 1)
            readme.write_text(f"{head}{MARK_START}\n{text}{MARK_END}{tail}", encoding="utf-8")
            return readme
    path = out / "summary.md"
    path.write_text(text, encoding="utf-8")
    return path


def flatten(x: Any, prefix: str = "") -> dict[str, float]:
    """Numeric leaves of a results tree by dotted path."""
    out: dict[str, float] = {}
    if isinstance(x, dict):
        for k, v in x.items():
            out |= flatten(v, f"{prefix}.{k}" if prefix else str(k))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            out |= flatten(v, f"{prefix}[{i}]")
    elif isinstance(x, int | float) and not isinstance(x, bool):
        out[prefix] = float(x)
    return out


def compare(old_path: Path, new: dict[str, Any], threshold: float = 0.1) -> list[str]:
    """Numbers that moved by more than ``threshold`` (relative) since an earlier results file."""
    old = flatten(json.loads(old_path.read_text(encoding="utf-8")))
    lines = []
    for key, value in flatten(new).items():
        if key.startswith("machine") or key not in old:
            continue
        before = old[key]
        scale = max(abs(before), abs(value), 1e-12)
        if abs(value - before) / scale > threshold:
            lines.append(f"{key}: {before:.4g} -> {value:.4g}")
    return lines


def main(argv: list[str] | None = None) -> int:
    """Run the sections, write the JSON, the figures and the tables."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="small counts (under 2 minutes)")
    parser.add_argument("--out", type=Path, default=HERE,
                        help="folder for results.json, figures/ and the tables (default: here)")
    parser.add_argument("--compare", type=Path, default=None,
                        help="an earlier results.json: print what moved by more than 10 %%")
    parser.add_argument("--scaling", action="store_true",
                        help="also section 5: workers, a Dask cluster, physics-only ratio")
    parser.add_argument("--only", nargs="+", default=None, metavar="SECTION",
                        choices=[s.name for s in SECTIONS],
                        help="run only these sections (keep the others recorded in --out)")
    args = parser.parse_args(argv)
    plan = QUICK if args.quick else FULL
    names = args.only or [*DEFAULT, *(["scaling"] if args.scaling else [])]
    out: Path = args.out
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results: dict[str, Any] = {"plan": plan.name, "plan_counts": asdict(plan),
                               "machine": machine()}
    old = recorded(out, plan) if args.only else {}
    kept = {s.name: old[s.name] for s in SECTIONS if s.name in old and s.name not in names}
    if kept:
        results["kept_from"] = {"date_utc": old["machine"]["date_utc"],
                                "git_commit": old["machine"]["git_commit"],
                                "sections": list(kept)}
    measured: dict[str, Any] = {}
    selected = [s for s in SECTIONS if s.name in names]
    for i, s in enumerate(selected):
        lead = f"[{plan.name}] " if i == 0 else (
            f"  done in {measured[selected[i - 1].name]['section_wall_s']:.0f} s; ")
        print(f"{lead}section {s.number}: {s.name}", flush=True)
        measured[s.name] = s.measure(plan, kept | measured)
    print(f"  done in {measured[selected[-1].name]['section_wall_s']:.0f} s", flush=True)
    for s in SECTIONS:
        if s.name in measured or s.name in kept:
            results[s.name] = measured.get(s.name, kept.get(s.name))
    results["maxrss_mib_end"] = maxrss_mib()
    results["total_wall_s"] = time.perf_counter() - t0
    results = finite(results)
    for s in SECTIONS:
        if s.figure is not None and s.name in results:
            s.figure(results[s.name], figures / s.figure_name)
    (out / "results.json").write_text(json.dumps(results, indent=1, allow_nan=False) + "\n",
                                      encoding="utf-8")
    text = markdown(results)
    where = write_markdown(out, text)
    print(text)
    print(f"wrote {out / 'results.json'}, {figures}/*.png, tables in {where}; "
          f"{results['total_wall_s']:.0f} s in all")
    if args.compare is not None:
        moved = compare(args.compare, results)
        print(f"{len(moved)} numbers moved by more than 10 % since {args.compare}:")
        print("\n".join(moved))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
