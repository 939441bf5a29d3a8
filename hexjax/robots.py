"""``python -m hexjax.robots``: one row per registered embodiment.

Columns: name, source, DoF per canonical part, nq/nv/nu, and whether the model loads in MJX
(``mjx.put_model``). A robot whose model cannot be found is listed with the reason instead.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import tyro
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from hexjax.embodiment import CANONICAL_PARTS, registry
from hexjax.errors import HexjaxError, command

_SHORT = {
    "left_arm": "l_arm",
    "right_arm": "r_arm",
    "left_hand": "l_hand",
    "right_hand": "r_hand",
    "left_leg": "l_leg",
    "right_leg": "r_leg",
    "head": "head",
    "waist": "waist",
    "others": "others",
}


@dataclass(frozen=True)
class Args:
    """List hexjax's robots."""

    robots: tuple[str, ...] = ()  # names to list (default: all registered)
    check_mjx: bool = True  # try mjx.put_model on each robot


def rows(args: Args) -> list[dict]:
    from mujoco import mjx

    out = []
    for name in args.robots or tuple(registry.names()):
        row = {"name": name, "source": registry.source_kind(name)}
        try:
            emb = registry.load(name)
        except HexjaxError as err:
            row["error"] = str(err)
            out.append(row)
            continue
        m = emb.mj_model
        row.update(
            dofs={
                p: emb.action_dims[p] if p != "others" else emb.state_dims[p]
                for p in CANONICAL_PARTS
            },
            nq=m.nq,
            nv=m.nv,
            nu=m.nu,
            source=emb.source if emb.source == "builtin" else f"real ({emb.source})",
        )
        if args.check_mjx:
            try:
                mjx.put_model(m)
                row["mjx"] = "yes"
            except Exception as err:  # report, don't crash: this is what the column is for
                row["mjx"] = f"no: {err}"
        out.append(row)
    return out


def main(args: Args) -> None:
    for name in args.robots:
        if name not in registry.names():
            from hexjax.errors import UnknownNameError

            raise UnknownNameError("robot", name, registry.names())
    table = Table(title="hexjax embodiments (DoF per canonical part; others = sensor values)")
    for col in ["name", "source", *(_SHORT[p] for p in CANONICAL_PARTS), "nq", "nv", "nu", "mjx"]:
        table.add_column(col)
    for row in rows(args):
        if "error" in row:
            table.add_row(
                row["name"], row["source"], *[""] * 12, f"[red]{escape(row['error'])}[/red]"
            )
            continue
        dofs = [str(row["dofs"][p]) for p in CANONICAL_PARTS]
        table.add_row(
            row["name"],
            row["source"],
            *dofs,
            str(row["nq"]),
            str(row["nv"]),
            str(row["nu"]),
            row.get("mjx", "-"),
        )
    Console(width=200).print(table)


@command
def cli(argv: list[str] | None = None) -> int:
    main(tyro.cli(Args, args=argv))
    return 0


if __name__ == "__main__":
    sys.exit(cli())
