"""Reference pages written from the code itself: the scenario keys (from
:data:`uavarm.scenario.SCHEMA`) and the CLI (from the argument parser), so the docs cannot drift
from what the program accepts. ``docs/scenario.md`` and ``docs/cli.md`` are these pages; a test
checks they are current, and ``uv run python -m uavarm.reference`` rewrites them.
"""

from __future__ import annotations

import argparse
import os

from uavarm.limits import LIMITS
from uavarm.scenario import SCHEMA

_SECTION_TEXT = {
    "": "Top-level keys. `lock` fixes named arm joints at given angles (radians) before the "
        "model is built, e.g. `lock = { wrist_roll = 0.0, wrist_yaw = 0.0 }`: a joint that does "
        "not turn about ±y (out of the arm's plane) must be locked; `--lock NAME=ANGLE` on the "
        "command line does the same.",
    "uav": "The vehicle's actuation over the URDF's `<uav>` element (published URDFs have "
           "none): give only the keys to change.",
    "target": "The EE target trajectory in the world frame (x forward, z up).",
    "obstacles": "Any number of `[[obstacles]]` tables: static or moving discs and boxes.",
    "region": "The feasible region: base positions from which the arm reaches the target.",
    "planner": "The space-time OMPL planner with time to collision (TTC) as validity and cost.",
}


def _default(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, str):
        return f'`"{v}"`'
    return f"`{v}`"


def _allowed(key) -> str:
    if key.choices:
        return ", ".join(f"`{c}`" for c in key.choices)
    parts = []
    if key.maximum is not None and key.kind in ("point", "points", "segments"):
        return f"each component within ±{key.maximum:g}"
    if key.minimum is not None:
        parts.append(f">= {key.minimum:g}")
    if key.above is not None:
        parts.append(f"> {key.above:g}")
    if key.maximum is not None:
        parts.append(f"<= {key.maximum:g}")
    return ", ".join(parts)


def scenario_markdown() -> str:
    """The scenario file reference (Markdown)."""
    out = ["# Scenario file reference", "",
           "A scenario is one TOML file; `uavarm scenarios` lists the embedded ones and every "
           "command takes a path or an embedded name. Keys not listed here are errors, as are "
           "wrong types and values out of range: the message names the file, the key and what is "
           "allowed. SI units throughout.", ""]
    for section, keys in SCHEMA.items():
        title = "Top level" if section == "" else (
            "[[obstacles]]" if section == "obstacles" else f"[{section}]")
        out += [f"## {title}", ""]
        if section in _SECTION_TEXT:
            out += [_SECTION_TEXT[section], ""]
        out += ["| key | type | default | unit | allowed | meaning |",
                "|---|---|---|---|---|---|"]
        for name, key in keys.items():
            text = key.help.replace("|", "\\|")
            out.append(f"| `{name}` | {key.kind} | {_default(key.default)} | {key.unit} "
                       f"| {_allowed(key)} | {text} |")
        out.append("")
    out += ["## Limits", "",
            "Sizes that uavarm checks before it allocates or loops for them (uavarm/limits.py), "
            "about 100 times what the default task needs. A scenario, URDF or target over one "
            "is refused with one line that names the key, its value and the limit.", "",
            "| limit | value | unit | bounds |", "|---|---|---|---|"]
    for name, lim in LIMITS.items():
        text = lim.help.replace("|", "\\|")
        out.append(f"| {name} | {lim.value:.10g} | {lim.unit} | {text} |")
    out.append("")
    return "\n".join(out)


def cli_markdown(parser: argparse.ArgumentParser) -> str:
    """The CLI reference (Markdown): the help text of every command, 100 columns wide."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal: make the page not depend on it
    try:
        return _cli_markdown(parser)
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old


def _cli_markdown(parser: argparse.ArgumentParser) -> str:
    out = ["# Command line reference", "",
           "Every command prints one line on stderr and exits with code 2 on bad input; `--json` "
           "prints machine-readable figures on stdout.", "", "```", parser.format_help().strip(),
           "```", ""]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        out += [f"## uavarm {name}", "", "```", p.format_help().strip(), "```", ""]
    return "\n".join(out)


def pages() -> dict[str, str]:
    """Reference pages by path relative to the repository root."""
    from uavarm.cli import build_parser

    return {"docs/scenario.md": scenario_markdown(), "docs/cli.md": cli_markdown(build_parser())}


if __name__ == "__main__":
    from pathlib import Path

    from uavarm._io import write_text_atomic

    root = Path(__file__).resolve().parent.parent
    for rel, text in pages().items():
        write_text_atomic(root / rel, text)
        print(f"wrote {rel}")
