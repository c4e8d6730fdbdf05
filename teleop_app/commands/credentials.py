"""`dexgen credentials`: where a rig's bus credentials are, and one role's files for an external program."""
from __future__ import annotations

import argparse
import logging
import shutil
from pathlib import Path

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.bus.security import ROLES

    p.description = ("Make (on first use) and show a rig's bus credentials: a password per role, a CA and a TLS "
                     "certificate per role, in ~/.config/dexgen/<rig>/ (0600 files). With --export ROLE --to DIR, "
                     "copy that role's files (ROLE.json, ROLE.key, ROLE.pem, ca.pem) for a program outside the "
                     "node table, e.g. a glove program as 'device', into DIR/<rig>/: on its machine `--credentials DIR` "
                     "(or TopologyConfig(credentials_home=DIR).bus_joining('device')) finds them (docs/bus.md, "
                     "'Identity on the bus').")
    p.add_argument("--rig", default="default", help="rig name")
    p.add_argument("--credentials", default=None, metavar="DIR", help="credentials home (default ~/.config/dexgen)")
    p.add_argument("--export", default=None, choices=ROLES, metavar="ROLE", help=f"a role: {', '.join(ROLES)}")
    p.add_argument("--to", default=None, metavar="DIR", help="--export writes DIR/<rig>/ (new or empty)")


def export_role(src: Path, role: str, dest: Path) -> list[Path]:
    """Copy one role's files and the rig's CA certificate (never the CA key or the dictionary) to dest, 0600/0700."""
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.bus.security import CA_CERT

    if dest.exists() and any(dest.iterdir()):
        raise FileExistsError(f"{dest} is not empty")
    dest.mkdir(parents=True, exist_ok=True, mode=0o700)
    dest.chmod(0o700)
    out = []
    for name in (f"{role}.json", f"{role}.key", f"{role}.pem", CA_CERT):
        target = dest / name
        shutil.copyfile(src / name, target)
        target.chmod(0o600)
        out.append(target)
    return out


def main(args: argparse.Namespace) -> int:
    # deferred: `dexgen --help` builds every subcommand's parser without loading its engine
    from teleop_app.bus.security import ensure_certificates

    home = Path(args.credentials) if args.credentials else None
    d = ensure_certificates(args.rig, home)
    print(f"rig {args.rig!r}: credentials in {d}")
    if args.export:
        if not args.to:
            log.error("--export needs --to DIR")
            return 2
        for f in export_role(d, args.export, Path(args.to) / args.rig):
            print(f"  {f}")
    return 0
