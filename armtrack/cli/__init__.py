"""Command-line interface: parses options, calls the library, maps errors to exit codes.

Each command lives in its own module ``armtrack.cli.cmd_<name>`` exposing a click
command named ``command``. Only modules that exist are registered, so ``--help``
lists only commands that work.
"""

from __future__ import annotations

import contextlib
import errno
import importlib
import importlib.util
import os
import sys
import traceback

import click

from .. import __version__
from ..errors import ArmtrackError, OutputError, signal_cause

# click >= 8.2 raises this for a group given no command (8.1 prints the help, exit 0)
_NO_ARGS_IS_HELP = getattr(click.exceptions, "NoArgsIsHelpError", ())

_COMMANDS = ("simulate", "info", "calibrate", "track", "plot", "compare", "summarize",
             "batch", "import", "optical")


class _Group(click.Group):
    """A click group whose commands turn ArmtrackError into one line and exit 2.

    click's own usage errors (a missing argument, a bad option value) get the same one-line
    form: ``armtrack: error: <what> (see 'armtrack CMD --help')``, exit 2.
    """

    def main(self, *args, standalone_mode: bool = True, **kwargs):
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        # the console script and python -m armtrack give no args (click reads sys.argv);
        # CliRunner and applications give them, and go on after the command
        _AS_COMMAND[0] = not args and kwargs.get("args") is None
        _lenient_output()
        with _sigterm_exits():
            try:
                return self._main(*args, **kwargs)
            except SystemError as exc:
                # a signal's exception raised while a compiled (numba) function ran comes
                # out wrapped (SystemError upon SystemError): end as the signal would have,
                # without a traceback
                cause = signal_cause(exc)
                if isinstance(cause, SystemExit):  # the handler said "terminated"
                    sys.exit(cause.code)
                if isinstance(cause, KeyboardInterrupt):
                    click.echo("armtrack: interrupted", err=True)
                    sys.exit(130)
                raise

    def _main(self, *args, **kwargs):
        try:
            rv = super().main(*args, standalone_mode=False, **kwargs)
        except _NO_ARGS_IS_HELP as exc:
            # 'armtrack' or 'armtrack import' alone: click's message is the whole help page;
            # say what is missing in the one line instead
            group, where = exc.ctx.command, exc.ctx.command_path
            what = ("format" if (group.subcommand_metavar or "").startswith("FORMAT")
                    else "command")
            names = ", ".join(group.list_commands(exc.ctx))
            sub = "" if exc.ctx.parent is None else f"{exc.ctx.info_name}: "
            click.echo(f"armtrack: error: {sub}no {what} given; expected one of {names} "
                       f"(see '{where} --help')", err=True)
            sys.exit(2)
        except click.UsageError as exc:
            where = exc.ctx.command_path if exc.ctx is not None else "armtrack"
            click.echo(f"armtrack: error: {exc.format_message()} (see '{where} --help')",
                       err=True)
            sys.exit(2)
        except click.exceptions.Abort:  # Ctrl-C: the shell's code for SIGINT, as batch's
            click.echo("armtrack: interrupted", err=True)
            sys.exit(130)
        except click.ClickException as exc:
            click.echo(f"armtrack: error: {exc.format_message()}", err=True)
            sys.exit(exc.exit_code)
        sys.exit(rv if isinstance(rv, int) else 0)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except ArmtrackError as exc:
            abort(exc, debug=bool(ctx.obj and ctx.obj.get("debug")))
        except BrokenPipeError as exc:
            if exc.filename is not None:
                raise
            # stdout's reader went away (`armtrack ... | head`): stop as a shell's SIGPIPE
            # would, without blaming -o; stdout is closed, so nothing more is written there
            with contextlib.suppress(OSError):
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            sys.exit(141)
        except OSError as exc:
            # the inputs are checked where they are read; what reaches here is a path that
            # cannot be written (a folder where a file should go, no permission, a full disk)
            from .common import dangling_link_message, dangling_link_on_the_way, file_in_the_way

            # a rename names the target second
            target = exc.filename2 if exc.filename2 is not None else exc.filename
            blocker = file_in_the_way(target) if target is not None else None
            link = (dangling_link_on_the_way(target)
                    if target is not None and exc.errno == errno.EEXIST else None)
            is_dir = target is not None and os.path.isdir(target)
            what = (dangling_link_message(link) if link is not None else
                    f"{blocker} is a file, not a folder; choose another -o"
                    if blocker is not None else
                    "is a folder; give -o a file name" if is_dir else
                    f"cannot write it: {exc.strerror or exc} (free space on its disk, or "
                    "choose another -o)" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else
                    f"cannot write it: {exc.strerror or exc} (check the -o path: its folder "
                    "must exist or be creatable, and be writable)")
            abort(OutputError(what, target), debug=bool(ctx.obj and ctx.obj.get("debug")))


_AS_COMMAND = [False]  # set when armtrack runs as the command itself, not embedded


def running_as_command() -> bool:
    """True when armtrack runs as its own command (the ``armtrack`` console script or
    ``python -m armtrack``, arguments from sys.argv), so the process ends when the command
    does; False when an application (a notebook, click's CliRunner) calls ``main(args)``
    and goes on afterwards."""
    return _AS_COMMAND[0]


def _lenient_output() -> None:
    """A file name that is not valid UTF-8 (Latin-1 bytes from Windows or a USB stick,
    which Python holds as surrogates) is printed as the bytes the file system has, as ls
    does, instead of ending the command with a UnicodeEncodeError; in a UTF-8 locale
    Python's stdout and stderr are strict."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, ValueError, OSError):
            stream.reconfigure(errors="surrogateescape")


def _sigterm_exits():
    """SIGTERM (kill, a cron job's timeout) ends any command as an exception, exit 143, so
    that the temporary files of :mod:`armtrack.io.atomic` are removed on the way out: no
    partial output. (``batch`` installs its own handler: it writes its summary first.)"""
    from .common import on_sigterm

    def handler(signum, frame):
        click.echo("armtrack: terminated", err=True)
        raise SystemExit(128 + signum)

    return on_sigterm(handler)


def abort(exc: BaseException, debug: bool = False) -> None:
    """The one error path: one line on stderr ('armtrack: error: ...'), exit code 2.

    With ``--debug`` the traceback is printed first.
    """
    if debug:
        traceback.print_exception(exc)
    msg = str(exc).replace("\n", " ")
    click.echo(f"armtrack: error: {msg}", err=True)
    sys.exit(getattr(exc, "exit_code", 2))


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="armtrack")
@click.option("--debug", is_flag=True, help="Show the full traceback of an error.")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """armtrack: shoulder and elbow joint angles from two wearable inertial sensors.

    A 5-DOF arm model (Pinocchio) and an unscented Kalman filter, after
    El-Gohary & McNames (IEEE TBME 2012). Exit codes: 0 success, 1 some work
    failed (batch), 2 bad input, config or usage.
    """
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


def _register() -> None:
    for name in _COMMANDS:
        mod_name = f"{__name__}.cmd_{name}"
        if importlib.util.find_spec(mod_name) is None:
            continue
        mod = importlib.import_module(mod_name)
        main.add_command(mod.command, name=name)


_register()
