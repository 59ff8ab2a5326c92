"""`cosim controller`: host one plug-in controller — or a process group — as its own process.

    cosim controller --carrier zenoh --connect tcp/127.0.0.1:7447 --run RUN --name c1 \
                     [--plugin-path DIR]...

The orchestrator starts these itself (`cosim.supervise`) for controllers with
`process = true` and for every process group (`process = "group-name"`, served with
`--name`/`--group` and the group's name); a user starts one by hand with the command the orchestrator prints.
The arguments name the carrier and how to reach the orchestrator; everything about the
plug-in arrives over the carrier (`cosim.controller_server`). `--plugin-path DIR`
(repeatable) adds folders where `module:Class` plug-ins are looked up on this machine,
before the folders the orchestrator sends (its scenario's folder and working directory).
Exit codes: see `cosim.supervise`.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Sequence

from .auth import KEY_ENV, Authenticator, read_key_file
from .controller_server import log, serve_controller
from .errors import BadInput
from .supervise import EXIT_BAD_INPUT, EXIT_ORPHANED, set_parent_death_signal

EPILOG = """\
examples:
  cosim controller --carrier zenoh --connect tcp/127.0.0.1:7447 --run demo --name c1
  cosim controller --carrier zenoh --zenoh-mode client --connect tcp/10.0.0.5:7447 --run demo --name c1
  cosim controller --carrier zenoh --connect tcp/10.0.0.5:7447 --run lab --name c1 --key-file lab.key
  cosim controller --carrier can --connect ws://127.0.0.1:54701 --run demo --name c1
  cosim controller --carrier can --can-interface socketcan --can-channel can0 --run demo --name c1
  cosim controller --carrier zenoh --connect tcp/127.0.0.1:7447 --run demo --name c1 --plugin-path ~/laws
  cosim controller --carrier zenoh --connect tcp/127.0.0.1:7447 --run demo --group agents-1

`cosim orchestrate` starts these itself for controllers with process = true; start one by
hand (another terminal or machine) with the endpoint and run id the orchestrator prints,
and the run's key file if it authenticates (key_file in the scenario's carrier table).
Exit codes: 0 stopped, 1 the plug-in failed, 2 bad arguments or key file, 3 no
orchestrator answered, 4 the orchestrator vanished, 5 refused (name claimed by another
process, or an unauthenticated controller in an authenticated run).
"""


def add_controller_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of `cosim controller` (the CLI's subcommand calls `controller_main`)."""
    parser.description = ("Host one plug-in controller in its own process: connect to the "
                          "orchestrator over Zenoh or CAN, receive the plug-in and its "
                          "configuration, serve the run's ticks until it stops.")
    parser.epilog = EPILOG
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("--carrier", choices=("zenoh", "can"), default="zenoh",
                        help="the run's carrier (default zenoh)")
    parser.add_argument("--run", "--run-id", dest="run", required=True, metavar="RUN_ID",
                        help="the run id the orchestrator printed")
    parser.add_argument("--name", "--group", dest="name", required=True,
                        help="the controller's name in the scenario, or the name of a process "
                             "group (process = \"group-name\"): this process then serves all "
                             "the group's controllers")
    parser.add_argument("--connect", "--endpoint", dest="connect", metavar="ENDPOINT",
                        help="zenoh: the orchestrator's (or router's) endpoint(s), comma-separated, "
                             "e.g. tcp/127.0.0.1:7447; can: the python-can-remote server, "
                             "e.g. ws://127.0.0.1:54701")
    parser.add_argument("--connect-timeout", type=float, default=60.0, metavar="S",
                        help="give up when no orchestrator answers within S seconds (default 60)")
    parser.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                        help="leave when nothing is heard from the orchestrator for S seconds "
                             "(default: what the orchestrator configures)")
    parser.add_argument("--plugin-path", action="append", default=[], metavar="DIR",
                        help="a folder where module:Class plug-ins are looked up (repeatable); "
                             "searched before the orchestrator's scenario folder and working "
                             "directory, then sys.path")
    parser.add_argument("--key-file", metavar="FILE",
                        help="the run's authentication key (a file only you can read, the one "
                             "the orchestrator's key_file names); spawned controllers get the "
                             f"key in the environment ({KEY_ENV})")
    parser.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)
    from .extras import carrier_module
    for kind in ("zenoh", "can"):     # a carrier whose extra is not installed has no options
        try:
            carrier_module(kind).add_arguments(parser)
        except BadInput:
            pass


def controller_main(args: argparse.Namespace) -> int:
    """Run `cosim controller` with parsed arguments; returns the process exit code."""
    in_thread = bool(getattr(args, "in_thread", False))
    if args.parent_pid is not None and not in_thread:
        if not set_parent_death_signal(args.parent_pid):
            os._exit(EXIT_ORPHANED)            # the parent died before we could ask the kernel
    try:
        from .extras import carrier_module
        carrier = carrier_module(args.carrier).controller_from_args(args)
        key = run_key(args)
        if key is not None:
            carrier.auth = Authenticator(key)
        return serve_controller(carrier, args.run, args.name, connect_timeout=args.connect_timeout,
                                idle_timeout=args.idle_timeout,
                                parent_pid=None if in_thread else args.parent_pid,
                                in_thread=in_thread, plugin_path=args.plugin_path)
    except BadInput as exc:
        log(str(exc))
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return EXIT_ORPHANED


def run_key(args: argparse.Namespace) -> bytes | None:
    """The key: handed over by a thread spawner, else --key-file, else the environment."""
    key = getattr(args, "key", None)
    if key is not None:
        return key
    if args.key_file:
        return read_key_file(args.key_file, "--key-file")
    env = os.environ.get(KEY_ENV)
    if env:
        try:
            return bytes.fromhex(env)
        except ValueError:
            raise BadInput(f"{KEY_ENV}: not a hex key") from None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="cosim controller")
    add_controller_arguments(parser)
    return controller_main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
