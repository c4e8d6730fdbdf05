"""Identity on the bus with Zenoh's own security: per-rig credentials, one role per node, and an access-control list.

Zenoh does the refusing, not our payload checks:

* **user-password authentication** (`transport/auth/usrpwd`): a node that listens accepts a link only from a peer
  whose user and password are in the rig's dictionary; a peer without them never gets a session.
* **TLS with client certificates** (`transport/link/tls`, `enable_mtls`; `tls/` endpoints): a rig CA signs one
  certificate per role (common name = the role). Both ends of every link prove a certificate of the rig's CA, so each
  node knows the role of every peer, the ones it dialled too (usrpwd tells only the side that checked the password),
  and the traffic is encrypted (what a `--host` rig on a lab network needs).
* **access control** (`access_control`): each node refuses, on ingress, a `put`/`delete` on a key that the sending
  peer's role does not own (`PUT_OWNERS`). The sender's role is its authenticated username or certificate name.

The credentials live outside the repository (`credentials_dir`, default ~/.config/dexgen/<rig>/, mode 0600 files in
a 0700 folder) and are made on first use. A node gets only its own role's user and password plus the dictionary it
needs to check others (`dictionary` file; table nodes listen, so they hold it); an external program is handed one
role's `<role>.json` (user and password, no dictionary).
"""
from __future__ import annotations

import dataclasses
import fcntl
import json
import logging
import os
import secrets
import shutil
import stat
import subprocess
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from . import keys

log = logging.getLogger(__name__)

# Roles: the table nodes by name, plus those of programs outside the table.
TABLE_ROLES: tuple[str, ...] = ("robot", "input", "retargeter", "guidance", "recorder", "console", "driver")
DEVICE = "device"  # an external glove program beside the input node: it may put glove/live only
MONITOR = "monitor"  # a tool that only listens (the sim monitor, dashboards)
ADMIN = "admin"  # the rig owner's fault injector (`dexgen bench faults`, tests): may put every key; no node has it
ROLES: tuple[str, ...] = (*TABLE_ROLES, DEVICE, MONITOR, ADMIN)

# Who may put each protected topic. A topic not listed is open to every authenticated role (heartbeats,
# trial/event, glove/live: glove/live goes to the robot only through the input node's relay).
PUT_OWNERS: dict[str, tuple[str, ...]] = {
    keys.GLOVE_FRAME: ("input", ADMIN),
    keys.TELEOP_COMMAND: ("retargeter", "driver", ADMIN),  # the scripted driver stands in for the retargeter
    keys.APP_CONFIG: ("console", ADMIN),
    keys.CONTROLLER_ACTION: ("guidance", ADMIN),
    keys.ROBOT_STATE: ("robot", ADMIN),
    keys.ROBOT_APPLIED: ("robot", ADMIN),
    keys.CAMERA_VIEW: ("input", ADMIN),
}

_ENV_HOME = "DEXGEN_CONFIG_HOME"
DICTIONARY = "dictionary"  # Zenoh's usrpwd dictionary_file: one `user:password` line per role


def may_put(role: str | None, topic: str) -> bool:
    """True if `role` may put `topic` under the ACL (None: a bus without identity, no ACL)."""
    if role is None:
        return True
    owners = PUT_OWNERS.get(topic)
    return owners is None or role in owners


def config_home() -> Path:
    """$DEXGEN_CONFIG_HOME, else $XDG_CONFIG_HOME/dexgen, else ~/.config/dexgen."""
    env = os.environ.get(_ENV_HOME)
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CONFIG_HOME")
    return (Path(xdg) if xdg else Path.home() / ".config") / "dexgen"


def credentials_dir(rig: str, home: Path | None = None) -> Path:
    return (home or config_home()) / rig


def _write_private(path: Path, text: str) -> None:
    # Created 0600 from the start (no window where the file is readable by others), then renamed into place.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _check_private(path: Path) -> None:
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        raise PermissionError(f"{path} is readable by others (mode {mode:o}); chmod 600 it or delete the folder "
                              "to make new credentials")


def ensure_credentials(rig: str, home: Path | None = None) -> Path:
    """The rig's credentials folder, made on first use: a random password per role in `dictionary` and in
    `<role>.json`, every file 0600, the folder 0700. Existing credentials are kept (every node of a rig, and every
    machine of it, must share them: copy the folder to the other machines).

    Nodes of one rig start at once, so the folder is written under a temporary name and renamed into place: the
    first rename wins and every process reads the winner's passwords."""
    d = credentials_dir(rig, home)
    dictionary = d / DICTIONARY
    if not dictionary.exists():
        if d.exists() and any(d.iterdir()):
            raise FileNotFoundError(f"{d} has no {DICTIONARY}: it holds one role's credentials only (an external "
                                    "program's); a node that listens needs the whole folder of the rig")
        d.parent.mkdir(parents=True, exist_ok=True)
        tmp = d.parent / f".{rig}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
        tmp.mkdir(mode=0o700)
        passwords = {role: secrets.token_urlsafe(24) for role in ROLES}
        for role, pw in passwords.items():
            _write_private(tmp / f"{role}.json", json.dumps({"user": role, "password": pw}) + "\n")
        _write_private(tmp / DICTIONARY, "".join(f"{role}:{pw}\n" for role, pw in passwords.items()))
        try:
            os.rename(tmp, d)  # atomic; fails if another process's folder is already there (not empty)
            log.info("bus: made new credentials for rig %r in %s", rig, d)
        except OSError:
            for f in tmp.iterdir():
                f.unlink()
            tmp.rmdir()
    _check_private(dictionary)
    return d


CA_CERT = "ca.pem"
_CA_KEY = "ca.key"  # signs the role certificates; stays in the rig's folder (0600)


def _openssl(*args: str, cwd: Path) -> None:
    openssl = shutil.which("openssl")
    if openssl is None:
        raise FileNotFoundError("TLS needs the `openssl` command to make the rig's certificates (or run --no-tls)")
    subprocess.run([openssl, *args], cwd=cwd, check=True, capture_output=True)


def _make_certificates(d: Path, rig: str) -> None:
    """A rig CA and, per role, an EC key and a certificate with common name = role (client and server use)."""
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    _openssl("req", "-x509", *ec, "-keyout", _CA_KEY, "-out", CA_CERT, "-days", "3650",
             "-subj", f"/CN=dexgen-{rig}-ca", cwd=d)
    (d / "ext.cnf").write_text("extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=DNS:dexgen-node\n")
    for role in ROLES:
        _openssl("req", *ec, "-keyout", f"{role}.key", "-out", f"{role}.csr", "-subj", f"/CN={role}", cwd=d)
        _openssl("x509", "-req", "-in", f"{role}.csr", "-CA", CA_CERT, "-CAkey", _CA_KEY, "-days", "3650",
                 "-set_serial", str(secrets.randbits(63)), "-extfile", "ext.cnf", "-out", f"{role}.pem", cwd=d)
        (d / f"{role}.csr").unlink()
    (d / "ext.cnf").unlink()
    for f in d.iterdir():
        os.chmod(f, 0o600)


def ensure_certificates(rig: str, home: Path | None = None) -> Path:
    """The rig's TLS material beside its passwords, made once (a folder made before TLS gets it added). Processes
    that start at once take a lock on the folder, so one set is made and every process uses it (a set is several
    files: a rename cannot make it appear at once, as it does for the passwords)."""
    d = ensure_credentials(rig, home)
    if (d / CA_CERT).exists():
        return d
    with open(d / ".tls.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if (d / CA_CERT).exists():  # made by the process that held the lock before us
            return d
        tmp = d / f".tls.{os.getpid()}.{secrets.token_hex(4)}.tmp"
        tmp.mkdir(mode=0o700)
        try:
            _make_certificates(tmp, rig)
            for f in sorted(tmp.iterdir(), key=lambda f: f.name == CA_CERT):  # the CA last: it says the set is whole
                os.replace(f, d / f.name)
            log.info("bus: made TLS certificates for rig %r in %s", rig, d)
        finally:
            for f in tmp.iterdir():
                f.unlink()
            tmp.rmdir()
    return d


@dataclass
class BusTLS:
    """One node's TLS identity: the rig's CA certificate and the role's key and certificate (paths)."""

    ca: str
    key: str
    cert: str

    def zenoh_block(self) -> dict[str, object]:
        # Names are not checked on connect: a rig's nodes are reached by IP, and the peer's role (its certificate's
        # common name, from the rig's CA) is what the ACL judges.
        return {"root_ca_certificate": self.ca, "enable_mtls": True, "verify_name_on_connect": False,
                "listen_private_key": self.key, "listen_certificate": self.cert,
                "connect_private_key": self.key, "connect_certificate": self.cert}

    @classmethod
    def for_role(cls, d: Path, role: str) -> BusTLS:
        for name in (CA_CERT, f"{role}.key", f"{role}.pem"):
            if not (d / name).exists():
                raise FileNotFoundError(f"{d / name} is missing: TLS needs the rig's {CA_CERT} and the role's key and "
                                        "certificate")
        _check_private(d / f"{role}.key")
        return cls(ca=str(d / CA_CERT), key=str(d / f"{role}.key"), cert=str(d / f"{role}.pem"))


@dataclass
class BusAuth:
    """One node's identity on a secured rig: its role (the Zenoh username), its password, the dictionary it checks
    peers against (None: it accepts no one, e.g. a program outside the table), and the rig's ACL."""

    user: str
    password: str
    dictionary_file: str | None = None
    acl: dict[str, object] | None = None
    tls: BusTLS | None = None  # None: usrpwd over plain TCP

    def __post_init__(self) -> None:
        if not self.user or ":" in self.user or not self.password:
            raise ValueError("BusAuth needs a user (no ':') and a password")
        if isinstance(self.tls, Mapping):
            self.tls = BusTLS(**self.tls)

    def zenoh_entries(self) -> dict[str, str]:
        """Config path -> JSON value, for zenoh.Config.insert_json5."""
        usrpwd: dict[str, str] = {"user": self.user, "password": self.password}
        if self.dictionary_file:
            usrpwd["dictionary_file"] = self.dictionary_file
        out = {"transport/auth/usrpwd": json.dumps(usrpwd)}
        if self.acl is not None:
            out["access_control"] = json.dumps(self.acl)
        if self.tls is not None:
            out["transport/link/tls"] = json.dumps(self.tls.zenoh_block())
        return out

    def to_dict(self) -> dict[str, object]:
        return {"user": self.user, "password": self.password, "dictionary_file": self.dictionary_file,
                "acl": self.acl, "tls": None if self.tls is None else dataclasses.asdict(self.tls)}

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> BusAuth:
        return cls(**d)  # type: ignore[arg-type]

    def __repr__(self) -> str:  # never print the password (configs are logged)
        return (f"BusAuth(user={self.user!r}, dictionary_file={self.dictionary_file!r}, acl={self.acl is not None}, "
                f"tls={self.tls is not None})")


def acl_config(rig: str) -> dict[str, object]:
    """The rig's `access_control` block: on ingress, refuse put/delete on a protected key from a role that does not
    own it; the role is the peer's username or its certificate's common name. Default permission is allow because,
    without TLS, Zenoh learns the username only of the peer that dialled in (the side that checked its password): a
    link this node dialled has no identity then, and its peer is the table node at that port — which stock Zenoh
    reaches only if it holds the rig's dictionary. With TLS every link has the peer's certificate name."""
    rules, subjects, policies = [], [], []
    for role in ROLES:
        denied = sorted(keys.key(t, rig) for t, owners in PUT_OWNERS.items() if role not in owners)
        if not denied:
            continue
        rules.append({"id": f"deny-{role}", "messages": ["put", "delete"], "flows": ["ingress"],
                      "permission": "deny", "key_exprs": denied})
        subjects.append({"id": role, "usernames": [role]})
        subjects.append({"id": f"{role}-cert", "cert_common_names": [role]})
        policies.append({"id": f"policy-{role}", "rules": [f"deny-{role}"], "subjects": [role, f"{role}-cert"]})
    return {"enabled": True, "default_permission": "allow", "rules": rules, "subjects": subjects,
            "policies": policies}


def role_auth(rig: str, role: str, home: Path | None = None, accept: bool = True, tls: bool = False) -> BusAuth:
    """The BusAuth of `role` on `rig` (credentials made on first use). accept=False leaves out the dictionary: a
    program that never listens for table nodes (a joiner) needs only its own password. tls=True adds the role's
    certificate (made with the rig's on first use)."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}; roles: {ROLES}")
    d = credentials_dir(rig, home)
    cred_file = d / f"{role}.json"
    if accept or not cred_file.exists():  # a joiner may hold its own role's file only
        ensure_credentials(rig, home)
    _check_private(cred_file)
    cred = json.loads(cred_file.read_text())
    if tls and not (d / CA_CERT).exists():
        ensure_certificates(rig, home)
    return BusAuth(user=cred["user"], password=cred["password"],
                   dictionary_file=str(d / DICTIONARY) if accept else None, acl=acl_config(rig),
                   tls=BusTLS.for_role(d, role) if tls else None)


def load_auth_file(path: str | Path, rig: str, tls: bool = False) -> BusAuth:
    """A BusAuth from a `<role>.json` handed to an external program (user and password only; with tls, the role's
    `.key`/`.pem` and the rig's ca.pem beside it)."""
    p = Path(path)
    _check_private(p)
    cred = json.loads(p.read_text())
    return BusAuth(user=cred["user"], password=cred["password"], acl=acl_config(rig),
                   tls=BusTLS.for_role(p.parent, cred["user"]) if tls else None)
