"""The access-control list a listener (backend or router) enforces when it has a users file.

Default deny. Every authenticated user may read: subscribe to ``state``,
``events`` and ``lidar``, watch the backend's liveliness, ask ``config``,
``description`` and ``map``. On top of that, by role (docs/protocol.md
"Access control"):

- ``operator`` ``u``: put commands only under ``hexapod/*/cmd/u/*`` and upload
  terrain only on ``hexapod/*/terrain/u``, so the key a command arrives on
  names its sender and nobody can put under another's name; only ``u`` may
  subscribe to ``hexapod/*/reply/u/**``, where the backend tells it alone why
  a command was refused;
- ``console`` ``g`` (a gateway that logs its own users in): put under
  ``hexapod/*/cmd/g/*/*`` and query ``hexapod/*/terrain/g/*``, the extra chunk
  naming the console's user ("alice via g");
- ``backend``: the robot's own session when it meets the others through a
  router: the only one that may put ``state``, ``events``, ``lidar``, hold the
  ``alive`` token, put replies, declare the queryables and subscribe to commands;
- ``viewer``: reading only.

Each user may also ask ``hexapod/*/access/<own name>``, which the listener
answers with the user's role (how a refused viewer learns why).

Declarations the listener forwards *to* a user (egress) are allowed, so that
routing works; what a user may declare itself (ingress) is what its role lists.
A query needs both flows: ingress from the caller, egress toward the responder.
"""

from __future__ import annotations

from typing import Any

ROLES = ("operator", "viewer", "console", "backend")

ROOT = "hexapod/*"
TELEMETRY = [f"{ROOT}/{key}" for key in ("state", "events", "lidar")]
READ_QUERIES = [f"{ROOT}/{key}" for key in ("config", "description", "map")]
ALIVE = [f"{ROOT}/alive"]
BACKEND_QUERYABLES = [*READ_QUERIES, f"{ROOT}/terrain/**"]
EVERYTHING = ["hexapod/**"]
ROUTING_DECLARATIONS = ["declare_subscriber", "declare_queryable", "declare_liveliness_subscriber"]


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": key_exprs}


def _shared_rules() -> list[dict[str, Any]]:
    """What every authenticated user may do: read telemetry, liveliness and the read-only queries."""
    return [
        _rule("read-subscribe", "ingress", ["declare_subscriber"], TELEMETRY),
        _rule("read-receive", "egress", ["put"], TELEMETRY),
        _rule("read-alive", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], ALIVE),
        _rule("read-alive-token", "egress", ["liveliness_token"], ALIVE),
        _rule("read-query", "ingress", ["query"], READ_QUERIES),
        _rule("read-reply", "egress", ["reply"], READ_QUERIES),
        _rule("routing", "egress", ROUTING_DECLARATIONS, EVERYTHING),
    ]


def _sender_rules(rule_id: str, command_keys: str, terrain_key: str, reply_keys: str) -> list[dict[str, Any]]:
    return [
        _rule(f"{rule_id}-commands", "ingress", ["put"], [command_keys]),
        _rule(f"{rule_id}-replies", "ingress", ["declare_subscriber"], [reply_keys]),
        _rule(f"{rule_id}-reply-receive", "egress", ["put"], [reply_keys]),
        _rule(f"{rule_id}-terrain", "ingress", ["query"], [terrain_key]),
        _rule(f"{rule_id}-terrain-reply", "egress", ["reply"], [terrain_key]),
    ]


def _backend_rules() -> list[dict[str, Any]]:
    return [
        _rule("backend-publish", "ingress", ["put"], [*TELEMETRY, f"{ROOT}/reply/**"]),
        _rule("backend-alive", "ingress", ["liveliness_token"], ALIVE),
        _rule("backend-commands", "ingress", ["declare_subscriber"], [f"{ROOT}/cmd/**"]),
        _rule("backend-receive-commands", "egress", ["put"], [f"{ROOT}/cmd/**"]),
        _rule("backend-queryables", "ingress", ["declare_queryable"], BACKEND_QUERYABLES),
        _rule("backend-answer", "egress", ["query"], BACKEND_QUERYABLES),
        _rule("backend-replies", "ingress", ["reply"], BACKEND_QUERYABLES),
    ]


def access_control(users: dict[str, str]) -> dict[str, Any]:
    """The ``access_control`` section for ``users`` (name -> role): default deny, allows by role and name."""
    unknown = sorted({role for role in users.values() if role not in ROLES})
    if unknown:
        raise ValueError(f"role must be one of {', '.join(ROLES)}, got {unknown[0]!r}")
    rules = _shared_rules()
    subjects = [{"id": "everyone", "usernames": sorted(users)}]
    policies = [{"rules": [r["id"] for r in rules], "subjects": ["everyone"]}]
    backends = sorted(name for name, role in users.items() if role == "backend")
    if backends:
        backend_rules = _backend_rules()
        rules += backend_rules
        subjects.append({"id": "backends", "usernames": backends})
        policies.append({"rules": [r["id"] for r in backend_rules], "subjects": ["backends"]})
    for name, role in sorted(users.items()):
        access = f"{ROOT}/access/{name}"
        own = [_rule(f"access-{name}", "ingress", ["query"], [access]),
               _rule(f"access-{name}-reply", "egress", ["reply"], [access])]  # fmt: skip
        if role == "operator":
            own += _sender_rules(
                f"operator-{name}", f"{ROOT}/cmd/{name}/*", f"{ROOT}/terrain/{name}", f"{ROOT}/reply/{name}/**"
            )
        elif role == "console":
            own += _sender_rules(
                f"console-{name}", f"{ROOT}/cmd/{name}/*/*", f"{ROOT}/terrain/{name}/*", f"{ROOT}/reply/{name}/**"
            )
        rules += own
        subjects.append({"id": f"user-{name}", "usernames": [name]})
        policies.append({"rules": [r["id"] for r in own], "subjects": [f"user-{name}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
