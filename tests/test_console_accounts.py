"""The console's accounts (salted scrypt hashes, logins that expire), its Origin rule and host rule, and the ACL a
listener generates: pure logic, no browser, no Zenoh."""

from __future__ import annotations

import base64
import hashlib

import pytest

from backend.service.acl import access_control
from console.accounts import Accounts, LoginRefusedError, Role, add_account, hash_password, read_accounts
from console.accounts import verify_password as verify
from console.tabs import ConsoleAccess, check_host, gateway_problem
from console.web_guard import allowed_hosts, origin_allowed


def test_accounts_hash_is_salted_scrypt_and_verifies_only_the_password():
    first, second = hash_password("correct horse"), hash_password("correct horse")
    assert first != second and first.startswith("scrypt$14$8$1$")  # a fresh salt each time
    assert verify("correct horse", first) and verify("correct horse", second)
    assert not verify("correct horsE", first) and not verify("", first)
    salt = b"0123456789abcdef"
    expected = hashlib.scrypt(b"pw", salt=salt, n=2**14, r=8, p=1, maxmem=2**25, dklen=32)
    assert hash_password("pw", salt).endswith(base64.b64encode(expected).decode())


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        ("alice:hunter2hunter2:operator", "must be a scrypt hash"),
        ("alice:scrypt$14$8$1$c2FsdA==$AAAA:operator", "out of range"),
        ("alice:scrypt$99$8$1$c2FsdHNhbHQ=$" + "A" * 43 + "=:operator", "out of range"),
        ("alice:scrypt$x$8$1$c2FsdA==$AAAA:operator", "malformed"),
        ("alice:{hash}:admin", "role must be one of operator, viewer"),
        ("al/ice:{hash}:operator", "user name must be"),
        ("alice:{hash}", "expected name:scrypt-hash:role"),
    ],
)
def test_accounts_file_refuses_plaintext_and_malformed_lines_naming_the_line(tmp_path, line, reason):
    path = tmp_path / "users.txt"
    path.write_text("# console users\n" + line.format(hash=hash_password("password1")) + "\n")
    with pytest.raises(ValueError, match=f"users.txt:2: .*{reason}"):
        read_accounts(path)


def test_accounts_login_refuses_wrong_passwords_and_unknown_names_alike_and_expires(tmp_path):
    path = tmp_path / "users.txt"
    add_account(path, "alice", "alice-secret", Role.OPERATOR)
    add_account(path, "vic", "vic-secret", Role.VIEWER)
    accounts = Accounts(path, session_s=60.0)
    login = accounts.login("alice", "alice-secret", now_s=100.0)
    assert (login.name, login.role, login.expires_s) == ("alice", Role.OPERATOR, 160.0)
    assert not login.expired(159.9) and login.expired(160.0)
    assert accounts.login("vic", "vic-secret").role is Role.VIEWER
    for name, password in (("alice", "vic-secret"), ("mallory", "alice-secret"), ("", "")):
        with pytest.raises(LoginRefusedError, match=r"^wrong user name or password$"):
            accounts.login(name, password)
    with pytest.raises(ValueError, match="session timeout"):
        Accounts(path, session_s=0.0)


def test_web_guard_allows_only_our_own_origins_with_our_port():
    hosts = allowed_hosts("127.0.0.1")
    extra = frozenset({"https://robot.lan:8443"})
    for origin in ("http://127.0.0.1:8080", "http://localhost:8080", "https://localhost:8080", "http://[::1]:8080",
                   "https://robot.lan:8443"):  # fmt: skip
        assert origin_allowed(origin, hosts, 8080, extra), origin
    for origin in (None, "", "null", "http://evil.example", "http://evil.example:8080", "http://127.0.0.1:9999",
                   "http://127.0.0.1", "file://", "ws://127.0.0.1:8080", "http://127.0.0.1.evil.example:8080",
                   "http://[::1", "https://robot.lan:8080"):  # fmt: skip
        assert not origin_allowed(origin, hosts, 8080, extra), origin
    assert "10.0.0.5" in allowed_hosts("10.0.0.5") and "0.0.0.0" not in allowed_hosts("0.0.0.0")


def test_console_host_beyond_loopback_needs_a_users_file(tmp_path):
    for host in ("127.0.0.1", "localhost", "127.0.0.2", "::1"):
        check_host(host, ConsoleAccess())
    for host in ("0.0.0.0", "::", "192.168.1.7"):
        with pytest.raises(ValueError, match=f"refusing to serve the console on {host} without --users"):
            check_host(host, ConsoleAccess())
    path = tmp_path / "users.txt"
    add_account(path, "alice", "alice-secret", Role.OPERATOR)
    check_host("0.0.0.0", ConsoleAccess(accounts=Accounts(path, 60.0)))


def _allows(acl: dict, user: str, flow: str, message: str, key: str) -> bool:
    """Whether the generated ACL has an allow for this (exact key; the real matching is Zenoh's, tested live)."""
    subjects = {s["id"] for s in acl["subjects"] if user in s["usernames"]}
    rule_ids = {r for p in acl["policies"] if subjects & set(p["subjects"]) for r in p["rules"]}
    return any(r["id"] in rule_ids and flow in r["flows"] and message in r["messages"] and key in r["key_exprs"]
               for r in acl["rules"])  # fmt: skip


def test_acl_denies_by_default_and_allows_by_role_and_name():
    acl = access_control({"robot": "backend", "alice": "operator", "vic": "viewer", "console": "console"})
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert _allows(acl, "alice", "ingress", "put", "hexapod/*/cmd/alice/*")
    assert not _allows(acl, "alice", "ingress", "put", "hexapod/*/cmd/vic/*")
    assert _allows(acl, "console", "ingress", "put", "hexapod/*/cmd/console/*/*")
    assert _allows(acl, "alice", "ingress", "query", "hexapod/*/terrain/alice")
    assert _allows(acl, "robot", "ingress", "put", "hexapod/*/state")
    assert _allows(acl, "robot", "ingress", "declare_queryable", "hexapod/*/terrain/**")
    for user in ("alice", "vic", "console"):
        assert not _allows(acl, user, "ingress", "put", "hexapod/*/state")
        assert not _allows(acl, user, "ingress", "declare_queryable", "hexapod/*/terrain/**")
        assert not _allows(acl, user, "ingress", "declare_subscriber", "hexapod/*/cmd/**")
        assert _allows(acl, user, "ingress", "declare_subscriber", "hexapod/*/state")
        assert _allows(acl, user, "ingress", "query", f"hexapod/*/access/{user}")
    assert not any("vic" in r["id"] and "put" in r["messages"] for r in acl["rules"])
    with pytest.raises(ValueError, match="role must be one of"):
        access_control({"eve": "admin"})


def test_console_gateway_problem_names_a_zenoh_user_without_the_console_role():
    assert gateway_problem("console", None) is None  # no authentication: nothing is dropped
    assert gateway_problem("console", {"v": 1, "user": "console", "role": "console", "may_command": True}) is None
    note = gateway_problem("alice", {"v": 1, "user": "alice", "role": "operator", "may_command": True})
    assert note is not None and "'alice' has role operator, not console" in note
