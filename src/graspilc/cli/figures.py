"""Commands that draw: ``view`` (frames, films), ``report`` and ``compare``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from graspilc.cli.options import ID_HELP, STORE_HELP, open_store
from graspilc.cli.output import console, err_console, fail, print_json, run_or_fail

__all__ = ["compare_campaigns", "report", "view"]


def view(
    out: str = typer.Option("grasp_frames", help="Folder for the PNG frames."),
    object_name: str = typer.Option("spool", "--object", help="spool, ball or dowel."),
    frames: int = typer.Option(12, help="Number of frames."),
    film: str | None = typer.Option(
        None, "--film", help="Film a controlled grasp instead: FILE.gif (or .mp4 with ffmpeg)."
    ),
    campaign_id: int | None = typer.Option(
        None, "--campaign", help="--film: replay this stored MuJoCo campaign's grasp."
    ),
    store: str | None = typer.Option(None, "--store", help="--film: store of --campaign."),
    run: int = typer.Option(0, "--run", help="--film: learning run of the grasp."),
    iteration: int | None = typer.Option(
        None, "--iteration", help="--film: iteration of the grasp (default: the last)."
    ),
    finger: str | None = typer.Option(None, "--finger", help="--film: finger to look at."),
    camera: str = typer.Option("finger", "--camera", help="--film: finger (close-up) or hand."),
    width: int = typer.Option(480, "--width", help="--film: image width (pixels)."),
    height: int = typer.Option(360, "--height", help="--film: image height (pixels)."),
    every: int = typer.Option(2, "--every", help="--film: film every N-th control period."),
) -> None:
    """Render a five-finger grasp of the MuJoCo hand to PNG frames (offscreen).

    With --film: replay a stored grasp (of --campaign, or of a short campaign run for it
    into a temporary store) and write an animated GIF of the controlled finger on the
    object with the stored force and reference drawn beside it.
    """
    import os
    from pathlib import Path

    os.environ.setdefault("MUJOCO_GL", "egl")
    if film is not None:
        _film(
            film,
            campaign_id,
            store,
            object_name,
            run,
            iteration,
            finger,
            camera,
            (width, height),
            every,
        )
        return
    if not 1 <= frames <= 1000:
        fail(f"--frames: expected 1 to 1000 frames, found {frames}")
    if Path(out).exists() and not Path(out).is_dir():
        fail(f"--out: expected a folder for the frames, found the file {out}; give a folder")

    def job() -> list[Any]:
        from graspilc.atomicfile import written_into
        from graspilc.hands.mujoco import render_grasp

        # Every frame, or none: a Ctrl+C leaves no unreadable PNG, a link there is refused.
        with written_into(Path(out), "frames") as stage:
            names = [f.name for f in render_grasp(stage, object_name, n_frames=frames)]
        return [Path(out) / n for n in names]

    files = run_or_fail(job)
    console.print(f"wrote {len(files)} frames to {out}/ (last: {files[-1].name})")


def _film(
    path: str,
    campaign_id: int | None,
    store: str | None,
    object_name: str,
    run: int,
    iteration: int | None,
    finger: str | None,
    camera: str,
    size: tuple[int, int],
    every: int,
) -> None:
    """`graspilc view --film`: film a stored grasp (running a short campaign if none given)."""
    import tempfile

    from graspilc.view import film_grasp

    def job() -> Any:
        if campaign_id is not None:
            with open_store(store) as db:
                return film_grasp(
                    db, campaign_id, path, object_name, run, iteration, finger, camera, *size, every
                )
        from graspilc import campaign
        from graspilc.config import make_config
        from graspilc.store import Store

        cfg = make_config(
            {
                "backend": "mujoco",
                "objects": [object_name],
                "runs": 1,
                "iterations": 2 if iteration is None else iteration,
                "fingers": [finger or "thumb"],
            }
        )
        err_console.print(
            f"running a short campaign ({object_name}, 1 run, iterations "
            f"0..{cfg.iterations}) to film its last grasp ..."
        )
        with tempfile.TemporaryDirectory() as tmp, Store(Path(tmp) / "view.sqlite") as db:
            cid = campaign.start(cfg, db)
            return film_grasp(db, cid, path, object_name, 0, None, finger, camera, *size, every)

    result = run_or_fail(job)
    console.print(
        f"wrote {result.path} ({result.frames} frames) and {result.sidecar}; replayed force "
        f"within {result.replay_max_deviation_n:.3g} N of the stored grasp",
        highlight=False,
        soft_wrap=True,
    )


def report(
    campaign_id: int = typer.Argument(..., metavar="ID", help=ID_HELP),
    store: str | None = typer.Option(None, "--store", help=STORE_HELP),
    out: str | None = typer.Option(
        None, "--out", help="Output folder (default: report-ID in the current folder)."
    ),
    study: bool = typer.Option(
        False, "--study", help="ID is a study (`graspilc study`): its figures, in study-ID."
    ),
) -> None:
    """Write a campaign's figures (PNG, SVG, each with its data as JSON) and an HTML page
    that shows them into a folder; move or share the folder whole (the page links the
    files beside it, and loads nothing from elsewhere)."""
    from graspilc.report.page import write_report

    if study:
        from graspilc.report.study import write_study_report

        with open_store(store) as db:
            page = run_or_fail(
                lambda: write_study_report(db, campaign_id, out or f"study-{campaign_id}")
            )
        console.print(f"wrote {page}", highlight=False, soft_wrap=True)
        return
    with open_store(store) as db:
        page = run_or_fail(lambda: write_report(db, campaign_id, out or f"report-{campaign_id}"))
    console.print(f"wrote {page}", highlight=False, soft_wrap=True)


def compare_campaigns(
    campaigns: list[str] = typer.Argument(
        ..., metavar="ID|PATH:ID ...", help="Campaigns: ID (in --store) or PATH:ID."
    ),
    store: list[str] | None = typer.Option(
        None,
        "--store",
        help="Store of the plain IDs: one for all, or one per ID in order (repeat --store).",
    ),
    out: str | None = typer.Option(
        None, "--out", help="Output folder (default: compare-ID-ID... in the current folder)."
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the numbers as JSON, no figures."),
) -> None:
    """Compare campaigns on shared axes: error norm per iteration, converged error, settings."""
    from functools import partial

    from graspilc.report.compare import compare, parse_ref, write_comparison

    stores = store or []
    plain = [c for c in campaigns if ":" not in c]
    if len(stores) > 1 and len(stores) != len(plain):
        fail(
            f"--store: expected one store for every plain ID or one per ID, found "
            f"{len(stores)} stores for {len(plain)} IDs; or name each campaign as PATH:ID"
        )
    given = iter(stores)

    def store_of(text: str) -> str | None:
        if ":" in text:
            return None  # PATH:ID names its own store
        return next(given) if len(stores) > 1 else (stores[0] if stores else None)

    refs = [run_or_fail(partial(parse_ref, c, store_of(c))) for c in campaigns]
    result = run_or_fail(lambda: compare(refs))
    if as_json:
        print_json(result.as_dict())
        return
    folder = out or "compare-" + "-".join(str(r.id) for r in refs)
    page = run_or_fail(lambda: write_comparison(result, folder))
    console.print(f"wrote {page}", highlight=False, soft_wrap=True)
