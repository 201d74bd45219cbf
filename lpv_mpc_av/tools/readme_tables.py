"""The README's and docs/parameters.md's generated tables, from the code's own specs.

    python -m lpv_mpc_av.tools.readme_tables           # rewrite the blocks in README.md and docs/parameters.md
    python -m lpv_mpc_av.tools.readme_tables --check   # exit 1 naming every block that differs from the code

Sources: the topic contract (:mod:`av_foundation.ros.topics`: ``TOPIC_TYPES``, ``LATCHED``, what a
run records and what a bag must hold), the launch file's
arguments (:data:`lpv_mpc_av.launch_spec.LAUNCH_ARGUMENTS`) and each node's declared parameters
(:func:`av_plant_sim.node.specs`, :func:`reference_publisher.node.specs`,
:func:`av_foundation.ros.params.controller_specs` and the controller node's own
:func:`lpv_mpc_controller.node_params.node_specs`). ``test/test_docs.py`` runs the check. The blocks are
delimited as :mod:`lpv_mpc_av.tools.doc_blocks` describes.
"""
from __future__ import annotations

import argparse
import pathlib
import sys

from lpv_mpc_av.tools.doc_blocks import BlockError, read_block, replace_block

ROOT = pathlib.Path(__file__).resolve().parents[2]
README = "README.md"
PARAMETERS = "docs/parameters.md"
RO_NOTE = " (read-only: restart the node to change it)"


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(e) for e in v) + "]"
    if v == "":
        return "''"
    return str(v)


def _qos(q) -> str:
    if q is None:
        return "-"
    return (f"{'reliable' if q.reliable else 'best effort'}, depth {q.depth}"
            + (", transient local (latched)" if q.latched else ""))


def topics_table() -> str:
    from av_foundation.ros import topics as T
    lines = ["| topic | type | the package's publisher offers | its subscriber requests | recorded by default |",
             "|---|---|---|---|---|"]
    for name, typ in T.TOPIC_TYPES.items():
        lines.append(f"| `{name}` | `{typ}` | {_qos(T.OFFERED.get(name))} | {_qos(T.REQUESTED.get(name))} | "
                     f"{'yes' if name in T.DEFAULT_TOPICS else 'no'} |")
    return "\n".join(lines)


def launch_arguments_table() -> str:
    from lpv_mpc_av.launch_spec import LAUNCH_ARGUMENTS
    lines = ["| argument | default | meaning |", "|---|---|---|"]
    for name, default, desc in LAUNCH_ARGUMENTS:
        lines.append(f"| `{name}` | `{_value(default)}` | {_cell(desc)} |")
    return "\n".join(lines)


def parameter_table(specs) -> str:
    lines = ["| parameter | type | default | range or choices | at run time | description |",
             "|---|---|---|---|---|---|"]
    for s in specs:
        rng = f"[{s.lo:g}, {s.hi:g}]" if s.lo is not None else (" \\| ".join(s.choices) if s.choices else "")
        desc = s.description[:-len(RO_NOTE)] if s.description.endswith(RO_NOTE) else s.description
        lines.append(f"| `{s.name}` | {s.kind} | `{_cell(_value(s.default))}` | {rng} | "
                     f"{'read-only' if s.read_only else 'settable'} | {_cell(desc)} |")
    return "\n".join(lines)


def node_parameters() -> dict[str, list]:
    """Node -> its declared parameters (Spec lists), as the nodes declare them."""
    from av_foundation.ros.params import EXECUTOR, controller_specs
    from av_plant_sim import node as plant_node
    from lpv_mpc_controller import node_params as controller_node
    from reference_publisher import node as reference_node
    return {"plant": plant_node.specs() + [EXECUTOR], "reference": reference_node.specs() + [EXECUTOR],
            "controller (MPC, constraints, vehicle, paths: config/controller.yaml)": controller_specs(),
            "controller (node)": controller_node.node_specs() + [EXECUTOR]}


def nodes_summary(params: dict[str, list]) -> str:
    counts = {"plant": len(params["plant"]), "reference": len(params["reference"]),
              "controller": sum(len(v) for k, v in params.items() if k.startswith("controller"))}
    lines = ["| node (`ros2 run lpv_mpc_av ...`) | parameters | shipped file | settable at run time |",
             "|---|---:|---|---|"]
    for node, n in counts.items():
        specs = [s for k, v in params.items() if k.split()[0] == node for s in v]
        settable = ", ".join(f"`{s.name}`" for s in specs if not s.read_only) or "none"
        lines.append(f"| `{node}` | {n} ([table]({PARAMETERS}#{node})) | `config/{node}.yaml` | {settable} |")
    return "\n".join(lines)


def blocks() -> dict[str, dict[str, str]]:
    """File (relative to the repository) -> block name -> the block's generated content."""
    params = node_parameters()
    out = {README: {"topics": topics_table(), "launch-arguments": launch_arguments_table(),
                    "node-parameters": nodes_summary(params)},
           PARAMETERS: {"topics": topics_table(), "launch-arguments": launch_arguments_table()}}
    for node, specs in params.items():
        out[PARAMETERS]["parameters:" + node.split()[0] + ("-node" if node == "controller (node)" else "")] = \
            parameter_table(specs)
    return out


def stale(root: pathlib.Path = ROOT) -> list[str]:
    """``file: block`` for every generated block whose text differs from the code's (or is missing)."""
    bad = []
    for rel, named in blocks().items():
        text = (root / rel).read_text()
        for name, body in named.items():
            try:
                if read_block(text, name) != body.strip("\n"):
                    bad.append(f"{rel}: {name}")
            except BlockError:
                bad.append(f"{rel}: {name} (no block)")
    return bad


def write(root: pathlib.Path = ROOT) -> list[str]:
    """Rewrite every generated block; returns the files that changed."""
    changed = []
    for rel, named in blocks().items():
        path = root / rel
        text = path.read_text()
        new = text
        for name, body in named.items():
            try:
                new = replace_block(new, name, body)
            except BlockError as exc:
                raise SystemExit(f"readme_tables: {rel}: {exc}") from None
        if new != text:
            path.write_text(new)
            changed.append(rel)
    return changed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lpv_mpc_av.tools.readme_tables", description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 when a block differs from the code")
    args = ap.parse_args(argv)
    if args.check:
        bad = stale()
        for b in bad:
            print(f"stale: {b} (run python -m lpv_mpc_av.tools.readme_tables)", file=sys.stderr)
        return 1 if bad else 0
    changed = write()
    print("rewrote " + ", ".join(changed) if changed else "up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
