"""``python -m tuner.daemon [--config FILE]``: the same as ``tuner daemon``."""

import argparse
import sys

from tuner.daemon.cli import add_parser

parser = argparse.ArgumentParser(prog="python -m tuner.daemon")
add_parser(parser.add_subparsers(dest="command"))
args = parser.parse_args(["daemon", *sys.argv[1:]])
sys.exit(args.func(args))
