"""The closed loops behind the README's headline figures, written into docs/measurements.md.

Every row is one ``lpv-mpc sim`` command, run in this process exactly as the command line would
run it (:func:`lpv_mpc_av.cli.main`: the same parser, preset, plant and
:func:`lpv_mpc_av.sim.simulate`), and its figures are read back from the ``metrics.json`` it
writes (cross-track error from :mod:`lpv_mpc_av.metrics`, as ``lpv-mpc compare`` tabulates
them). The command is printed beside its figures, so each one can be reproduced alone.

- ``thesis``: the thesis's three comparisons (ramp, parabola, U-shape; thesis Figures 5.1, 5.8,
  5.15) with the thesis setting (``--preset thesis``: Np = Nc = 10, Ts = 0.05 s, the thesis's
  weights of each scenario), every controller;
- ``default``: the shipped default (``--preset default``: config/controller.yaml) on the same
  scenarios and the double lane change, every controller;
- ``pso``: the thesis's weights against the PSO-tuned ones shipped in
  ``config/weights/pso_<scenario>_lpv.yaml`` (thesis setting, ``lpv`` and ``lpv-thesis``);
- ``headline``: the README's table, a subset of the first two (``lpv`` and ``lti``).

Usage:
    python bench/measurements.py            # rewrite docs/measurements.md's blocks and README.md's headline
    python bench/measurements.py --quick    # 5 s per run, printed only (or --out FILE: a copy to write)

Figures are deterministic (no timing): the same code gives the same table on any machine.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import pathlib
import shlex
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lpv_mpc_av.tools.doc_blocks import write_block  # noqa: E402

CONTROLLERS = ("lpv", "lti", "lpv-thesis", "ltv", "nmpc")
THESIS_SCENARIOS = ("ramp", "parabola", "u_shape")
DEFAULT_SCENARIOS = ("ramp", "parabola", "u_shape", "lane_change")
HEADLINE = [("thesis", s, c) for s in THESIS_SCENARIOS for c in ("lpv", "lti")] + \
           [("default", "lane_change", c) for c in ("lpv", "lti")]
QUICK_DURATION = 5.0
SCENARIO_NAMES = {"ramp": "ramp", "parabola": "parabola", "u_shape": "U-shape", "lane_change": "double lane change"}
HEAD = "| scenario | controller | cross-track RMS [m] | cross-track max [m] | fitness | outcome | command |"
SEP = "|---|---|---:|---:|---:|---|---|"
HEADLINE_HEAD = "| scenario | controller | cross-track RMS [m] | cross-track max [m] | outcome |"
HEADLINE_SEP = "|---|---|---:|---:|---|"


PSO_CONTROLLERS = ("lpv", "lpv-thesis")
PSO_HEAD = "| scenario | weights | controller | cross-track RMS [m] | cross-track max [m] | fitness | outcome | command |"
PSO_SEP = "|---|---|---|---:|---:|---:|---|---|"


def command(preset: str, scenario: str, controller: str, duration: float | None, weights: str | None = None) -> list[str]:
    argv = ["sim", "--scenario", scenario, "--controller", controller, "--preset", preset]
    if weights is not None:
        argv += ["--weights", weights]
    if duration is not None:
        argv += ["--duration", f"{duration:g}"]
    return argv


def run(argv: list[str]) -> dict:
    """One ``lpv-mpc sim`` command in this process; its metrics.json."""
    from lpv_mpc_av import cli
    with tempfile.TemporaryDirectory(prefix="lpv-mpc-measurements-") as tmp:
        out = pathlib.Path(tmp) / "run"
        log = io.StringIO()
        with contextlib.redirect_stdout(log):
            code = cli.main(argv + ["--out", str(out)])
        if code not in (0, 3):  # 3: the run failed (diverged), its figures are data
            raise SystemExit(f"bench/measurements.py: lpv-mpc {shlex.join(argv)} exited {code}:\n{log.getvalue()}")
        return json.loads((out / "metrics.json").read_text())


def outcome(m: dict) -> str:
    return m.get("aborted") or "completed"


def row(preset, scenario, controller, m, argv, headline=False, weights=None) -> str:
    cells = [f"{SCENARIO_NAMES[scenario]} ({preset})"] + ([weights] if weights else []) + \
            [f"`{controller}`", f"{m['cross_track_rms_m']:.4f}", f"{m['cross_track_max_m']:.4f}"]
    if headline:
        return "| " + " | ".join(cells + [outcome(m)]) + " |"
    cmd = "lpv-mpc " + shlex.join(argv) + " --out DIR"
    return "| " + " | ".join(cells + [f"{m['fitness']:.2f}", outcome(m), f"`{cmd}`"]) + " |"


def measure(duration: float | None, progress=True) -> dict:
    """(preset, scenario, controller) -> (argv, metrics) for every run of both sections."""
    cases = [("thesis", s, c) for s in THESIS_SCENARIOS for c in CONTROLLERS] + \
            [("default", s, c) for s in DEFAULT_SCENARIOS for c in CONTROLLERS] + \
            [("thesis", s, c, f"pso_{s}_lpv") for s in THESIS_SCENARIOS for c in PSO_CONTROLLERS]
    results = {}
    for i, case in enumerate(cases, 1):
        argv = command(*case[:3], duration, *case[3:])
        t0 = time.perf_counter()
        results[case] = (argv, run(argv))
        if progress:
            print(f"  {i}/{len(cases)}: lpv-mpc {shlex.join(argv)} ({time.perf_counter() - t0:.1f} s)",
                  file=sys.stderr, flush=True)
    return results


def section(results, preset, scenarios) -> str:
    lines = [HEAD, SEP]
    for s in scenarios:
        for c in CONTROLLERS:
            argv, m = results[(preset, s, c)]
            lines.append(row(preset, s, c, m, argv))
    return "\n".join(lines)


def pso_section(results) -> str:
    lines = [PSO_HEAD, PSO_SEP]
    for s in THESIS_SCENARIOS:
        for weights in ("thesis", f"pso_{s}_lpv"):
            for c in PSO_CONTROLLERS:
                argv, m = results[("thesis", s, c) if weights == "thesis" else ("thesis", s, c, weights)]
                label = "the thesis's" if weights == "thesis" else f"`config/weights/{weights}.yaml`"
                lines.append(row("thesis", s, c, m, argv, weights=label))
    return "\n".join(lines)


def headline(results) -> str:
    lines = [HEADLINE_HEAD, HEADLINE_SEP]
    for key in HEADLINE:
        argv, m = results[key]
        lines.append(row(*key, m, argv, headline=True))
    return "\n".join(lines)


def document(results, script_argv: str) -> dict[str, str]:
    note = f"Written by `python bench/measurements.py{(' ' + script_argv) if script_argv else ''}`."
    return {"measurements:thesis": note + "\n\n" + section(results, "thesis", THESIS_SCENARIOS),
            "measurements:default": note + "\n\n" + section(results, "default", DEFAULT_SCENARIOS),
            "measurements:pso": note + "\n\n" + pso_section(results),
            "measurements:headline": note + "\n\n" + headline(results)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"simulate {QUICK_DURATION:g} s per run (--duration {QUICK_DURATION:g} in every command); "
                         "writes only to --out, never to docs/measurements.md or README.md")
    ap.add_argument("--out", default=None, metavar="FILE.md",
                    help="write the tables into this file's blocks (default: docs/measurements.md; with --quick: "
                         "print only)")
    ap.add_argument("--no-readme", action="store_true", help="leave README.md's headline block alone")
    args = ap.parse_args(argv)
    results = measure(QUICK_DURATION if args.quick else None)
    blocks = document(results, "--quick" if args.quick else "")
    for name, body in blocks.items():
        print(f"## {name}\n\n{body}\n")
    if args.quick and args.out is None:
        return 0
    out = pathlib.Path(args.out) if args.out else ROOT / "docs" / "measurements.md"
    for name, body in blocks.items():
        write_block(out, name, body)
    print(f"wrote {out}", file=sys.stderr)
    if not args.quick and not args.no_readme and args.out is None:
        write_block(ROOT / "README.md", "headline", headline(results))
        print(f"wrote {ROOT / 'README.md'} (headline)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
