"""`cellctl demo [--out DIR]`: the whole cycle on the simulated cell; DIR/summary.json.

The robot twin (TCP), the Helios twin (GigE Vision) and the daemon's Modbus server run on loopback;
a PLC client sends Reset and Start. The cell starts uncalibrated: the calibrate recipe (3) measures
the camera's mount and optics on the A1 checkerboard; then the 2.5 m² double-curved mesh is scanned
coarsely from 16 poses and from planned refined views, its grid points fused, surface, area and
volume built and the spray path planned (recipe 1), and the spray recipe (2) runs that path.
Progress goes to stderr; the summary is compared with the truth."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparsers.add_parser("demo", help="the full simulated cell cycle (twins on loopback); DIR/summary.json")
    parser.add_argument("--out", type=Path, default=Path("demo-out"), help="output folder (default demo-out)")
    parser.add_argument(
        "--recipe", type=int, default=1, help="recipe run after calibrating (default 1; then 2 sprays its path)"
    )
    parser.add_argument("--frames", type=int, default=4, help="frames accumulated per capture (default 4)")
    parser.add_argument(
        "--seed",
        type=int,
        default=None,
        help="the simulated cell's seed (sim.seed: the arm's error, the noise; default 1)",
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    import logging

    from cellctl.cell.demo import print_summary, run_demo
    from cellctl.cell.recipe import load_recipes
    from cellctl.errors import CellctlError

    if not 1 <= args.frames <= 256:
        raise CellctlError(f"--frames must be between 1 and 256 (frames accumulated per capture), got {args.frames}")
    if args.seed is not None and not 0 <= args.seed < 2**32:
        raise CellctlError(f"--seed must be between 0 and {2**32 - 1} (sim.seed), got {args.seed}")
    recipes = load_recipes()
    if args.recipe not in recipes:  # before any twin starts
        have = ", ".join(f"{number} ({recipe.name})" for number, recipe in sorted(recipes.items()))
        raise CellctlError(f"--recipe {args.recipe} names no recipe (have {have})")
    if not getattr(args, "verbose", False):
        logging.getLogger().setLevel(logging.WARNING)  # the progress lines, not every module's INFO
    summary = run_demo(args.out, recipe=args.recipe, frames_averaged=args.frames, seed=args.seed)
    print_summary(summary)
    print(Path(args.out) / "summary.json")
    sys.stdout.flush()
    return 0
