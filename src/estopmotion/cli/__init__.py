"""The ``estopmotion`` command: a thin layer over the library.

Subcommands live one per module in this package and are imported lazily, so ``--help`` is
fast and a heavy dependency of one stage never slows another.  Every user mistake raised as
an :class:`~estopmotion.errors.EStopMotionError` becomes one ``error:`` line on stderr and exit
code 2, without a traceback.
"""
from __future__ import annotations

import importlib
import os
import sys

import click

from .. import __version__
from ..errors import EStopMotionError

# name -> "module:attribute"; a module that does not exist yet is simply not offered.
COMMANDS: dict[str, str] = {
    "demo": "estopmotion.cli.demo:demo",
    "init": "estopmotion.cli.project:init",
    "reconstruct": "estopmotion.cli.project:reconstruct",
    "clean": "estopmotion.cli.clean:clean",
    "check": "estopmotion.cli.inspect:check",
    "info": "estopmotion.cli.inspect:info",
    "register": "estopmotion.cli.register:register",
    "deform": "estopmotion.cli.deform:deform",
    "interpolate": "estopmotion.cli.interpolate:interpolate",
    "pick": "estopmotion.cli.pick:pick",
    "segment": "estopmotion.cli.segment:segment",
    "blender-addon": "estopmotion.cli.blender:blender_addon",
    "blend": "estopmotion.cli.blender:blend",
    "analyse": "estopmotion.cli.analyse:analyse",
    "landmarks": "estopmotion.cli.landmarks:landmarks",
}


class LazyGroup(click.Group):
    """Loads a command's module only to run it (or show its own help).

    ``estopmotion --help`` lists every command with the first line of its docstring, read
    from the module's source (:func:`_short_help`) rather than by importing it: a command
    module's option defaults come from the library's dataclasses, whose modules pull in
    numpy and SciPy (start-up, docs/benchmarks.md).
    """

    def list_commands(self, ctx):
        return [n for n in COMMANDS if _spec(n) is not None]

    def get_command(self, ctx, name):
        return self._load(name)

    def format_commands(self, ctx, formatter):
        rows = [(n, _short_help(n) or "") for n in self.list_commands(ctx)]
        if rows:
            width = formatter.width - 6 - max(len(n) for n, _ in rows)
            with formatter.section("Commands"):
                formatter.write_dl([(n, click.utils.make_default_short_help(h, width)) for n, h in rows])

    @staticmethod
    def _load(name):
        target = COMMANDS.get(name)
        if target is None:
            return None
        mod_name, attr = target.split(":")
        try:
            mod = importlib.import_module(mod_name)
        except ModuleNotFoundError as exc:
            if exc.name == mod_name:
                return None
            raise
        return getattr(mod, attr, None)


def _spec(name: str):
    import importlib.util

    mod_name = COMMANDS[name].split(":")[0]
    try:
        return importlib.util.find_spec(mod_name)
    except ModuleNotFoundError:
        return None


def _short_help(name: str) -> str | None:
    """The command function's docstring, first paragraph, from its module's source (no import)."""
    import ast

    spec = _spec(name)
    attr = COMMANDS[name].split(":")[1]
    try:
        tree = ast.parse(open(spec.origin, encoding="utf-8").read())
    except (OSError, SyntaxError, TypeError, AttributeError):
        cmd = LazyGroup._load(name)
        return cmd.get_short_help_str() if cmd is not None else None
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == attr:
            doc = ast.get_docstring(node) or ""
            return " ".join(doc.split("\n\n")[0].split())
    cmd = LazyGroup._load(name)  # defined some other way: ask the command itself
    return cmd.get_short_help_str() if cmd is not None else None


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="estopmotion")
def cli():
    """E-StopMotion: scanned plasticine key poses in, one-connectivity animation out.

    Typical flow: `clean` each scan, `register` the template onto every pose (optionally
    `deform` it like clay first), `interpolate` in-betweens; `reconstruct` does all of it
    from a character.toml, `demo` on the bundled character.
    """


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the CLI, mapping user errors to one line and exit code 2."""
    try:
        rv = cli.main(args=argv, prog_name="estopmotion", standalone_mode=False)
        return int(rv) if isinstance(rv, int) else 0
    except EStopMotionError as exc:
        click.echo(f"error: {exc}", err=True)
        code = 2
    except click.exceptions.Exit as exc:
        code = exc.exit_code
    except click.exceptions.Abort:
        click.echo("error: interrupted; no partial output was written", err=True)
        code = 130
    except click.ClickException as exc:
        msg = exc.format_message()
        ctx = getattr(exc, "ctx", None)
        where = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
        click.echo(f"error: {msg}{where}", err=True)
        code = exc.exit_code
    except KeyboardInterrupt:
        click.echo("error: interrupted; no partial output was written", err=True)
        code = 130
    except Exception as exc:  # a bug, not a user mistake: still one line unless debugging
        if os.environ.get("ESTOPMOTION_DEBUG"):
            raise
        click.echo(f"error: internal error: {type(exc).__name__}: {exc} (set ESTOPMOTION_DEBUG=1 for a traceback)", err=True)
        code = 1
    return code


def entry() -> None:  # pragma: no cover - console_scripts shim
    sys.exit(main())
