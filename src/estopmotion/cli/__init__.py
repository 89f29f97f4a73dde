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
    def list_commands(self, ctx):
        return [n for n in COMMANDS if self._load(n) is not None]

    def get_command(self, ctx, name):
        return self._load(name)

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
