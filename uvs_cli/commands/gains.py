"""`uvs calibrate-bounds`: damping gains from the bounds of A, (31), and --check of a config's."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional

import typer

if TYPE_CHECKING:
    from rich.console import Console
    from rich.table import Table

from uvs_cli.commands.format import out_alias, print_json, same_file
from uvs_cli.commands.shell import EXIT_CHECK_FAILED, app, console, errors
from uvs_cli.errors import UvsError, apart
from uvs_cli.files import refuse_existing, write_text
from uvs_cli.version import __version__


def _check_gain_option(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise UvsError(f"--{name}: must be > 0, got {value:g}")


def _conditions_table(title: str, gains: Any, conditions: list[Any]) -> "Table":
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    for c in ("gain", "value", "lower bound (31)", "formula", "ok"):
        table.add_column(c, justify="right" if c in ("value", "lower bound (31)") else "left")
    for c in conditions:
        table.add_row(
            c.name,
            f"{c.value:.10g}", f"{c.lower_bound:.10g}", c.formula,
            "[green]yes[/green]" if c.ok else "[bold red]NO[/bold red]",
        )  # fmt: skip
    return table


def _print_gain_report(source: Any, preconditioned: bool, bounds: Any, title: str,
                       gains: Any, conditions: list[Any]) -> "Console":
    """The report both calibrate-bounds and --check print: the bounds used, (31) line by line, the gains."""
    con = console()
    pre = ", of T·A with preconditioning" if preconditioned else ""
    con.print(f"bounds ({source}{pre}): {_bounds_line(bounds)}")
    con.print(_conditions_table(title, gains, conditions))
    for line in _gains_lines(gains):
        con.print(line)
    return con


def _gain_report(source: Any, preconditioned: bool, bounds: Any, gains: Any, conditions: list[Any],
                 **extra: Any) -> dict:
    """What --json prints for calibrate-bounds and --check: the same numbers as the tables."""
    return {
        "source": str(source), "preconditioned": bool(preconditioned),
        "bounds": {"a11": list(bounds.a11), "a22": list(bounds.a22), "a12_max": bounds.a12_max,
                   "a13_max": bounds.a13_max, "a23_max": bounds.a23_max},
        "conditions": [{"gain": c.name, "value": c.value, "lower_bound": c.lower_bound,
                        "formula": c.formula, "ok": bool(c.ok)} for c in conditions],
        "gains": {k: float(getattr(gains, k)) for k in ("k11", "k22", "k33", "k21", "k31", "k32", "k1", "k2", "k3")},
        **extra,
    }


def _gains_lines(g: Any) -> list[str]:
    return [
        f"k11 = {g.k11:.10g}, k22 = {g.k22:.10g}, k33 = {g.k33:.10g}",
        f"k1 = k11 + 2 = {g.k1:.10g}",
        f"k2 = k21 + k22 + 1 = {g.k2:.10g}",
        f"k3 = k31 + k32 + k33 = {g.k3:.10g}",
    ]


def _bounds_line(b: Any) -> str:
    return (
        f"a11 ∈ ({b.a11[0]:.10g}, {b.a11[1]:.10g}), a22 ∈ ({b.a22[0]:.10g}, {b.a22[1]:.10g}), "
        f"|a12| < {b.a12_max:.10g}, |a13| < {b.a13_max:.10g}, |a23| < {b.a23_max:.10g}"
    )


def _short(x: float, slack: float) -> float:
    """``x`` to 15 significant digits, as a file is read (0.0006875, not 0.0006875000000000001),
    unless that takes it down by more than ``slack`` relative (a damping gain is margin × its (31)
    lower bound: it may lose a few parts in 1e16 only while margin − 1 is far larger)."""
    y = float(f"{x:.15g}") if math.isfinite(x) else x
    return y if y >= x or (x - y) < 1e-3 * slack * x else x


def _write_gains_yaml(path: Path, gains: Any, source: Path, margin: float) -> None:
    import yaml

    doc = {
        "gains": {
            "rotation": {
                k: _short(float(getattr(gains, k)), (margin - 1.0) if k in ("k21", "k31", "k32") else 1.0)
                for k in ("k11", "k22", "k33", "k21", "k31", "k32", "k1", "k2", "k3")
            }
        }
    }
    text = (
        f"# uvs calibrate-bounds {__version__}: damping gains = {margin:.12g} × their (31) lower bounds\n"
        f"# for the bounds of {source}. Merge into a config (k1, k2, k3 are derived, (30)).\n"
        + yaml.safe_dump(doc, sort_keys=False)
    )
    write_text(path, text)


@app.command("calibrate-bounds", short_help="Damping gains from the bounds of A, (31); --check.")
@errors
def calibrate_bounds(
    bounds_file: Optional[Path] = typer.Argument(None, metavar="[BOUNDS.yaml]", help="YAML holding a `bounds:` mapping, as in a config."),
    config: Optional[Path] = typer.Option(None, "-c", "--config", metavar="CONFIG", help="Take bounds (and k11, k22, k33, margin) from this config instead; only its bounds and gains are read."),
    k11: Optional[float] = typer.Option(None, "--k11", metavar="K", help="kω11 [default: the config's, else 1]."),
    k22: Optional[float] = typer.Option(None, "--k22", metavar="K", help="kω22 [default: the config's, else 1]."),
    k33: Optional[float] = typer.Option(None, "--k33", metavar="K", help="kω33 [default: the config's, else 1]."),
    margin: Optional[float] = typer.Option(None, "--margin", metavar="M", help="Each damping gain = margin × its (31) lower bound, margin > 1 [default: the config's, else 1.1]."),
    output: Optional[Path] = typer.Option(None, "-o", "--out", metavar="GAINS.yaml", help="Write gains: {rotation: {k11, k22, k33, k21, k31, k32, k1, k2, k3}} here."),
    output_alias: Optional[Path] = typer.Option(None, "--output", hidden=True),
    force: bool = typer.Option(False, "--force", help="Replace GAINS.yaml if it exists."),
    as_json: bool = typer.Option(False, "--json", help="Print the bounds, each (31) inequality and the gains as JSON."),
    check: Optional[Path] = typer.Option(None, "--check", metavar="CONFIG", help="Check the gains of CONFIG against (31) for its own bounds instead (for those of BOUNDS.yaml or -c when given): exit 1 on a violation."),
) -> None:
    """Damping gains kω21, kω31, kω32 satisfying (31) for the bounds of Assumption 1, or, with --check, whether a config's gains do; every inequality is printed with its numbers."""
    from uvs_cli import config as cfgmod
    from uvs_cli.control.gains import check_gains, damping_gains_from_bounds

    output = out_alias(output, output_alias)

    if check is not None:
        if output is not None or any(v is not None for v in (k11, k22, k33, margin)):
            raise UvsError("--check takes its gains from CONFIG: do not combine it with -o, --k11, --k22, --k33 or --margin")
        _check(check, bounds_file or config, cfgmod, as_json)
        return
    if (bounds_file is None) == (config is None):
        raise UvsError("give exactly one of BOUNDS.yaml or -c CONFIG (see uvs calibrate-bounds --help)")

    source = bounds_file if bounds_file is not None else config
    spec = None
    pre = None
    if config is not None:
        inputs = cfgmod.load_gain_inputs(config)
        bounds, spec, pre = cfgmod.effective_bounds(inputs), inputs.rotation, inputs.preconditioning
    else:
        bounds = cfgmod.load_bounds_file(bounds_file)
    defaults = cfgmod.DEFAULT_ROTATION
    k11 = k11 if k11 is not None else (spec.k11 if spec else defaults["k11"])
    k22 = k22 if k22 is not None else (spec.k22 if spec else defaults["k22"])
    k33 = k33 if k33 is not None else (spec.k33 if spec else defaults["k33"])
    if margin is None:
        margin = spec.margin if spec is not None and spec.margin is not None else defaults["margin"]
    for name, value in (("k11", k11), ("k22", k22), ("k33", k33)):
        _check_gain_option(name, value)
    if not (math.isfinite(margin) and margin > 1):
        raise UvsError(f"--margin: must be > 1, got {margin:g}")
    for path in (bounds_file, config):
        if output is not None and path is not None and same_file(output, path):
            raise UvsError(f"{output}: -o would overwrite the input file")
    refuse_existing(output, force=force)

    if spec is not None and spec.explicit:
        # what the user may have meant is --check: say which one this is
        typer.echo(f"uvs: note: {config} gives explicit k21, k31, k32: these are new gains from the margin "
                   f"instead (uvs calibrate-bounds --check {config} checks the config's own)", err=True)
    gains = damping_gains_from_bounds(bounds, k11, k22, k33, margin=margin)
    conditions = check_gains(bounds, gains)
    bad = [c for c in conditions if not c.ok]
    if bad:     # said before any report: stdout holds no table of gains that are not given
        raise UvsError(_no_gain(source, bad[0], bounds))
    if as_json:
        con = console(stderr=True)  # stdout holds the JSON only
    else:
        con = _print_gain_report(source, bool(pre), bounds, f"(31) with margin {margin:.12g}", gains, conditions)
    if output is not None:
        _write_gains_yaml(output, gains, source, margin)
        if not as_json:
            con.print(f"wrote {output}")
    if as_json:
        print_json(_gain_report(source, bool(pre), bounds, gains, conditions, margin=margin,
                                 out=str(output) if output is not None else None))


# the bound whose zero makes each (31) lower bound zero (k31's: a13_max, when a12_max or a23_max is 0 too)
_ZERO_KEY = {"k21": "a12_max", "k31": "a13_max", "k32": "a23_max"}


def _no_gain(source: Any, c: Any, bounds: Any) -> str:
    """Why (31) gives no damping gain for these bounds, naming the bound to change."""
    if not math.isfinite(c.lower_bound):
        return (f"{source}: bounds: the (31) lower bound of {c.name} overflows: bounds this far from a "
                f"camera's (too large, or too small) are not in pixels: give them in pixels")
    key = _ZERO_KEY.get(c.name, "")
    return (f"{source}: bounds.{key}: {getattr(bounds, key, 0):g} makes the (31) lower bound of {c.name} 0, and "
            f"(31) needs {c.name} > 0 strictly: bound it by a small positive number (a few pixels for the "
            f"skew a12 and the principal point's offsets)")


def _check(check: Path, bounds_source: Path | None, cfgmod: Any, as_json: bool = False) -> None:
    """--check: the gains of CONFIG against (31) for its bounds (or those of BOUNDS/-c)."""
    from uvs_cli.control.gains import preconditioned_bounds

    inputs = cfgmod.load_gain_inputs(check)
    where = bounds_source or check
    bounds = cfgmod.load_gain_inputs(bounds_source).bounds if bounds_source else inputs.bounds
    if inputs.preconditioning is not None:
        bounds = preconditioned_bounds(bounds, inputs.preconditioning.matrix())
    spec = inputs.rotation or cfgmod.RotationSpec(
        k11=cfgmod.DEFAULT_ROTATION["k11"], k22=cfgmod.DEFAULT_ROTATION["k22"],
        k33=cfgmod.DEFAULT_ROTATION["k33"], margin=cfgmod.DEFAULT_ROTATION["margin"],
    )  # fmt: skip
    gains, conditions = cfgmod.resolve_rotation_gains(spec, bounds)
    how = "explicit k21, k31, k32" if spec.explicit else f"damping gains from margin {spec.margin:.12g}"
    bad = [c for c in conditions if not c.ok]
    if as_json:
        print_json(_gain_report(where, inputs.preconditioning is not None, bounds, gains, conditions,
                                 check=str(check), gains_from=how, ok=not bad))
        if bad:
            raise typer.Exit(EXIT_CHECK_FAILED)
        return
    con = _print_gain_report(where, inputs.preconditioning is not None, bounds,
                             f"(31) for the gains of {check} ({how})", gains, conditions)
    bad = [c for c in conditions if not c.ok]
    if bad:
        con.print(
            f"[bold red]FAIL[/bold red]: {check}: "
            + "; ".join(
                "gains.rotation.{} = {} violates (31), needs > {}".format(c.name, *apart(c.value, c.lower_bound))
                for c in bad
            )
        )
        raise typer.Exit(EXIT_CHECK_FAILED)
    if bounds_source is None:
        con.print(f"[green]ok[/green]: the gains of {check} satisfy (31)")
        return
    con.print(f"[green]ok[/green]: the gains of {check} satisfy (31) for the bounds of {bounds_source}")
    own = inputs.bounds if inputs.preconditioning is None else \
        preconditioned_bounds(inputs.bounds, inputs.preconditioning.matrix())
    mine = [c for c in cfgmod.resolve_rotation_gains(spec, own)[1] if not c.ok]
    if mine:    # what uvs replay checks them against: it would refuse this config
        typer.echo(f"uvs: warning: {check}: its gains violate (31) for its own bounds ("
                   + "; ".join("{} = {} needs > {}".format(c.name, *apart(c.value, c.lower_bound)) for c in mine)
                   + "), which uvs replay checks: it refuses this config", err=True)
