"""The console's own users: salted scrypt password hashes in a file, checked at login; logins that expire.

File format, one user a line (``#`` starts a comment)::

    name:scrypt$<log2 n>$<r>$<p>$<salt, base64>$<hash, base64>:role

with role ``operator`` or ``viewer``. The file never holds a password: a line
whose middle field is not a scrypt hash is refused. ``hexapod console-user
FILE NAME --role ROLE`` adds or replaces a line. Pure logic plus file I/O; no
viser, no Zenoh.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import os
import time
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

from backend.wire.protocol import check_name

SCRYPT_LOG2_N = 14  # n = 16384, r = 8: 16 MiB and ~50 ms a check here, the cost a guess has to pay
SCRYPT_R = 8
SCRYPT_P = 1
SALT_BYTES = 16
HASH_BYTES = 32
MIN_PASSWORD_CHARS = 8
SCHEME = "scrypt"


class Role(Enum):
    """What a console user may do: an operator commands (one at a time, by the lease), a viewer watches."""

    OPERATOR = "operator"
    VIEWER = "viewer"


def hash_password(password: str, salt: bytes | None = None, log2_n: int = SCRYPT_LOG2_N) -> str:
    """``scrypt$log2n$r$p$salt$hash`` for ``password`` with a fresh random salt (or ``salt``)."""
    salt = os.urandom(SALT_BYTES) if salt is None else salt
    digest = _scrypt(password, salt, log2_n, SCRYPT_R, SCRYPT_P)
    b64 = base64.b64encode
    return f"{SCHEME}${log2_n}${SCRYPT_R}${SCRYPT_P}${b64(salt).decode()}${b64(digest).decode()}"


def _scrypt(password: str, salt: bytes, log2_n: int, r: int, p: int) -> bytes:
    n = 2**log2_n
    return hashlib.scrypt(password.encode(), salt=salt, n=n, r=r, p=p, maxmem=2 * 128 * r * n, dklen=HASH_BYTES)


def _parse_hash(stored: str) -> tuple[int, int, int, bytes, bytes]:
    """(log2 n, r, p, salt, hash) of a stored hash, or ValueError."""
    parts = stored.split("$")
    if len(parts) != 6 or parts[0] != SCHEME:
        raise ValueError("the password field must be a scrypt hash (make one with `hexapod console-user`)")
    try:
        log2_n, r, p = (int(v) for v in parts[1:4])
        salt, digest = base64.b64decode(parts[4], validate=True), base64.b64decode(parts[5], validate=True)
    except ValueError:
        raise ValueError("the scrypt hash is malformed") from None
    if not (10 <= log2_n <= 20 and 1 <= r <= 32 and 1 <= p <= 16 and len(salt) >= 8 and len(digest) == HASH_BYTES):
        raise ValueError("the scrypt parameters are out of range")
    return log2_n, r, p, salt, digest


def verify_password(password: str, stored: str) -> bool:
    """Whether ``password`` matches the stored hash (constant-time comparison)."""
    log2_n, r, p, salt, digest = _parse_hash(stored)
    return hmac.compare_digest(_scrypt(password, salt, log2_n, r, p), digest)


@dataclass(frozen=True)
class Account:
    name: str
    role: Role
    password_hash: str


def read_accounts(path: Path) -> dict[str, Account]:
    """name -> Account from the file; ValueError naming the line for anything else (a plaintext password too)."""
    accounts: dict[str, Account] = {}
    for number, raw in enumerate(Path(path).read_text().splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split(":")
        try:
            if len(parts) != 3:
                raise ValueError("expected name:scrypt-hash:role")
            name, stored, role = parts
            check_name(name)
            _parse_hash(stored)
            roles = ", ".join(r.value for r in Role)
            if role not in {r.value for r in Role}:
                raise ValueError(f"role must be one of {roles}, got {role!r}")
        except ValueError as err:
            raise ValueError(f"{path}:{number}: {err}") from None
        accounts[name] = Account(name, Role(role), stored)
    if not accounts:
        raise ValueError(f"{path}: no users")
    return accounts


def add_account(path: Path, name: str, password: str, role: Role) -> None:
    """Add ``name`` (or replace its line) with a fresh salted hash; the file is made readable by its owner only."""
    check_name(name)
    if len(password) < MIN_PASSWORD_CHARS:
        raise ValueError(f"a password needs at least {MIN_PASSWORD_CHARS} characters")
    path = Path(path)
    lines = path.read_text().splitlines() if path.exists() else []
    kept = [line for line in lines if line.split("#", 1)[0].strip().split(":", 1)[0] != name]
    kept.append(f"{name}:{hash_password(password)}:{role.value}")
    path.write_text("\n".join(kept) + "\n")
    path.chmod(0o600)


@dataclass(frozen=True)
class Login:
    """A tab's successful login; it ends at ``expires_s`` (monotonic)."""

    name: str
    role: Role
    expires_s: float

    def expired(self, now_s: float) -> bool:
        return now_s >= self.expires_s


class LoginRefusedError(Exception):
    """Wrong user name or password (the text never says which)."""


class Accounts:
    """The users file, loaded once: ``login(name, password)`` returns a Login or raises LoginRefusedError."""

    def __init__(self, path: Path, session_s: float) -> None:
        if not 1.0 <= session_s <= 7 * 86400.0:
            raise ValueError(f"session timeout must be in [1 s, 7 days], got {session_s!r}")
        self.path = Path(path)
        self.session_s = session_s
        self._accounts = read_accounts(self.path)
        self._dummy_hash = hash_password("not a password")  # unknown names cost as much as wrong passwords

    def login(self, name: str, password: str, now_s: float | None = None) -> Login:
        account = self._accounts.get(name.strip())
        ok = verify_password(password, account.password_hash if account else self._dummy_hash)
        if account is None or not ok:
            raise LoginRefusedError("wrong user name or password")
        start = time.monotonic() if now_s is None else now_s
        return Login(account.name, account.role, start + self.session_s)
