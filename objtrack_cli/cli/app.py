"""The Typer app, and the one edge where an error becomes a message and an exit code.

Every command is registered with `command()`: it expands the command's option groups
(cli/options.py), adds `--debug`, and runs the body under `guarded`, the only place that
turns an ObjtrackError into `objtrack: error: ...` and anything else into an internal error.
"""

from __future__ import annotations

import functools
import inspect
import signal
import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer
from typer.core import TyperCommand, TyperGroup

from objtrack_cli import __version__, interrupts
from objtrack_cli.cli.options import expand_groups
from objtrack_cli.errors import ObjtrackError

EXIT_INTERNAL = 1
EXIT_DROPPED = 10
EXIT_INTERRUPTED = interrupts.EXIT_INTERRUPTED


class _PlainHelp:
    """--help without type placeholders: flags (--help and --install-completion included)
    and arguments show no `<bool>` or `<list[str]>`; an argument's metavar says it all."""

    def get_params(self, ctx):
        params = super().get_params(ctx)
        for p in params:
            if getattr(p, "is_flag", False) and p.metavar is None:
                p.metavar = ""
            if p.param_type_name == "argument":
                p.display_type_rich = lambda ctx: None  # Typer >= 0.20 draws the type here
        return params


class _OneLineUsage:
    """A mistyped command line (an unknown option, a value that does not parse) as the one
    `objtrack: error:` line every other error gets, instead of Typer's boxed panel."""

    def parse_args(self, ctx, args):
        _plain_coercion(self.get_params(ctx))
        try:
            return super().parse_args(ctx, args)
        except _ClickError as err:
            _usage_error(err, ctx)

    def resolve_command(self, ctx, args):
        try:
            return super().resolve_command(ctx, args)
        except _ClickError as err:
            _usage_error(err, ctx)


try:  # Typer 0.2x carries its own copy of Click; older ones use Click itself
    from typer._click.exceptions import ClickException as _ClickError
except ImportError:  # pragma: no cover - depends on the installed Typer
    from click.exceptions import ClickException as _ClickError


class _PlainValues:
    """Typer's coercion of one parameter, without Pydantic where none is needed.

    Typer (>= 0.2x) coerces every value, an option left out (None) included, through a Pydantic
    TypeAdapter it builds per parameter: importing Pydantic and building the adapters of a
    command's ~15 options cost more than half of `objtrack info`'s own time. An option left
    out, a number's declared default, a string, a list of strings and a plain path (checked by
    Typer's own path check) need none of that; any other value goes to the adapter Typer would
    have built."""

    def __init__(self, descriptor) -> None:
        self.descriptor = descriptor
        self.real = None

    def coerce(self, value, param, ctx):
        multi = param.multiple or param.nargs == -1
        if value is None:  # as Typer's RuntimeParam.coerce
            return () if multi else None
        try:
            plain = self._plain(value, multi, param, ctx)
        except (AttributeError, TypeError, ImportError):  # a Typer whose internals moved
            plain = None
        if plain is not None:
            return plain
        if self.real is None:
            from typer._coercion import build_runtime_param

            self.real = build_runtime_param(self.descriptor)
        return self.real.coerce(value, param=param, ctx=ctx)

    def _plain(self, value, multi: bool, param, ctx):
        """The value as Typer's adapter would give it, or None where only the adapter knows."""
        kind, info = self.descriptor.annotation, self.descriptor.parameter_info
        if info.parser is not None:
            return None
        if multi:  # a BAG... argument, a repeated --format
            ok = kind == list[str] and all(isinstance(v, str) for v in value)
            return list(value) if ok else None
        if kind in (int, float) and type(value) is kind and info.min is None and info.max is None:
            return value  # a default, as declared
        if not isinstance(value, str):
            return None
        if kind is str:
            return value
        if kind is Path and not self.descriptor.is_file:
            from typer._param_types import coerce_cli_path

            path = info.path_type or Path
            return coerce_cli_path(Path(value), info, path_type=path, param=param, ctx=ctx)
        return None


def _plain_coercion(params) -> None:
    """Give each Typer parameter not yet coerced a `_PlainValues`. This leans on Typer's
    private per-parameter hook (`_runtime_param`, filled on first use): a Typer without it, or
    without the builder `_PlainValues` hands other values to, keeps its own coercion."""
    try:
        from typer._coercion import build_runtime_param  # noqa: F401 - the fallback's builder
    except ImportError:  # pragma: no cover - depends on the installed Typer
        return
    for p in params:
        if getattr(p, "_runtime_param", False) is None and hasattr(p, "type_descriptor"):
            p._runtime_param = _PlainValues(p.type_descriptor)


def _usage_error(err: Exception, ctx) -> None:
    if type(err).__name__ == "NoArgsIsHelpError":  # `objtrack run` alone: its help
        raise err
    from objtrack_cli.cli.term import one_line

    text = one_line(err.format_message())
    typer.echo(f"objtrack: error: {text} (see '{ctx.command_path} --help')", err=True)
    raise typer.Exit(err.exit_code) from None


class ObjtrackGroup(_OneLineUsage, _PlainHelp, TyperGroup):
    pass


app = typer.Typer(
    cls=ObjtrackGroup,
    help="Keep the objects an RGB-D robot saw - where they are and what they are - from "
    "ROS1/ROS2 bags and MCAP.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


class ObjtrackCommand(_OneLineUsage, _PlainHelp, TyperCommand):
    """A command whose usage line names its arguments plainly (`BAG...`, not `{bags}...`)."""

    def collect_usage_pieces(self, ctx) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name != "argument":
                continue
            name = param.metavar or param.name.upper()
            if param.nargs != 1 and not name.endswith("..."):
                name += "..."
            pieces.append(name if param.required else f"[{name}]")
        return pieces


# ---------------------------------------------------------------- the error edge
def error_message(err: BaseException) -> str:
    """What went wrong, in one line: the user's to fix, the system's, or objtrack's bug
    (a library's multi-line message, a definition it quotes, collapsed by cli/term.py)."""
    from objtrack_cli.cli.term import one_line

    if isinstance(err, ObjtrackError):
        return one_line(str(err))
    if isinstance(err, OSError):  # an edge that should have named it did not: say what we know
        where = f"{err.filename}: " if err.filename else ""
        return one_line(f"{where}{err.strerror or err}")
    return (
        f"internal error ({type(err).__name__}: {one_line(str(err), 300)}), please report it; "
        "rerun with --debug for the traceback"
    )


def is_bug(err: BaseException) -> bool:
    return not isinstance(err, (ObjtrackError, OSError))


def format_error(message: str, bug: bool, where: str = "") -> str:
    """`objtrack: error: ...` (or `objtrack: internal error ...`), as printed on stderr."""
    from objtrack_cli.cli.term import one_line

    return ("objtrack: " if bug else "objtrack: error: ") + one_line(where + message, 800)


def error_line(err: BaseException, where: str = "") -> str:
    return format_error(error_message(err), is_bug(err), where)


def exit_code_of(err: BaseException) -> int:
    return err.exit_code if isinstance(err, ObjtrackError) else EXIT_INTERNAL


def guarded(body: Callable[[], object], debug: bool) -> object:
    """Run a command body: user errors as one line, bugs as one line (tracebacks with --debug)."""
    try:
        done = body()
        interrupts.check()  # one that landed where Python swallowed it
        return done
    except (typer.Exit, typer.Abort):
        raise
    except KeyboardInterrupt:
        interrupts.announced = True
        typer.echo("objtrack: interrupted; no partial results were left", err=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    except Exception as err:  # the edge: every error ends here as one line and an exit code
        if debug:
            traceback.print_exc()
        typer.echo(error_line(err), err=True)
        raise typer.Exit(exit_code_of(err)) from None


def debug_of(ctx: typer.Context) -> bool:
    obj = ctx.find_object(dict)
    return bool(obj and obj.get("debug"))


Debug = Annotated[bool, typer.Option("--debug", help="Show the traceback of an error.", metavar="")]


def command(name: str | None = None, on: typer.Typer | None = None) -> Callable:
    """Register `fn` as a command of `on` (objtrack's app): option groups expanded, `--debug`,
    the error edge."""

    def register(fn: Callable) -> Callable:
        body = expand_groups(fn)
        sig = inspect.signature(body)
        params = list(sig.parameters.values())
        # The command's own Context parameter, if it takes one (Typer fills only one).
        own = next((p.name for p in params if p.annotation is typer.Context), None)
        extra = [
            inspect.Parameter(
                "objtrack_debug", inspect.Parameter.KEYWORD_ONLY, default=False, annotation=Debug
            )
        ]
        if own is None:
            extra.append(
                inspect.Parameter(
                    "objtrack_ctx", inspect.Parameter.KEYWORD_ONLY, annotation=typer.Context
                )
            )

        @functools.wraps(fn)
        def run(*, objtrack_debug: bool = False, **kwargs):
            ctx = kwargs[own] if own else kwargs.pop("objtrack_ctx")
            obj = ctx.ensure_object(dict)
            obj["debug"] = bool(obj.get("debug")) or objtrack_debug
            return guarded(lambda: body(**kwargs), obj["debug"])

        run.__signature__ = sig.replace(parameters=[*params, *extra])
        run.__annotations__ = {p.name: p.annotation for p in [*params, *extra]}
        del run.__wrapped__  # Typer must read the signature above, not fn's
        (on or app).command(name or fn.__name__, cls=ObjtrackCommand)(run)
        return fn

    return register


# ---------------------------------------------------------------- the root
def _version(value: bool) -> None:
    if value:
        typer.echo(f"objtrack {__version__}")
        raise typer.Exit()


def _interrupt(_signum, _frame):
    interrupts.request()
    if not interrupts.announced:  # once the command says it stops, a second signal waits
        raise KeyboardInterrupt  # (raised while it says so, it would leave it unsaid)


def _unraisable(info) -> None:
    """A Ctrl-C that landed in a finalizer: recorded (interrupts), not printed as a traceback."""
    if not isinstance(info.exc_value, KeyboardInterrupt):
        sys.__unraisablehook__(info)


@app.callback()
def _root(
    ctx: typer.Context,
    debug: Debug = False,
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            help="Print the version and exit.",
            callback=_version,
            is_eager=True,
            metavar="",
        ),
    ] = False,
) -> None:
    ctx.ensure_object(dict)["debug"] = debug
    interrupts.requested = False  # a command of its own (tests run many in one process)
    interrupts.announced = False
    for sig in interrupts.stop_signals():
        signal.signal(sig, _interrupt)
    sys.unraisablehook = _unraisable


def main() -> None:
    app(prog_name="objtrack")
