"""`dexgen run`: start the application's nodes as supervised processes and shut them down on Ctrl-C."""
from __future__ import annotations

import argparse

from teleop_app.commands import sim


def add_arguments(p: argparse.ArgumentParser) -> None:
    sim.add_arguments(p)
    p.add_argument("--headless", action="store_true", help="no web console (the console is not built yet)")


def main(args: argparse.Namespace) -> int:
    # Until the input chain and the console exist, the app is the robot node driven by the scripted driver.
    return sim.main(args)
