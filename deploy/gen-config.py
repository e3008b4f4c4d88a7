#!/usr/bin/env python3
"""Write the Zenoh configurations of a secured odocal deployment (mutual TLS + access control).

    python deploy/gen-config.py --out DIR --certs /etc/odocal/certs \\
        --router tls/router.lab:7447 --fleet default A B C

writes into DIR

* ``router.json5`` — the Zenoh router: TLS listener, client certificates required, and the
  access-control rules (one rule per robot: an agent may publish only under its own keys);
* ``coordinator.json5`` — client with the ``coordinator`` certificate (pushes parameters,
  starts runs);
* ``observer.json5`` — client with the read-only ``observer`` certificate;
* ``agent-<id>.json5`` — one per robot, client with the ``agent-<id>`` certificate.

``--certs`` is where the certificates of ``deploy/gen-certs.sh`` are **on the machines that
run the processes** (written into the files as given; relative paths are resolved by Zenoh
against each process's working directory). Only the Python standard library is used: the
output is JSON, which is valid JSON5. The rules are explained in ``deploy/README.md``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

CHUNK = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")  # odocal's key-chunk rule (schemas/keys.py)

# Every message type Zenoh 1.10's access control filters (AclMessage), except `delete`
# (odocal never deletes).
READ_MESSAGES = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
ALL_MESSAGES = ["put", "query", "reply", "declare_queryable", "liveliness_token", *READ_MESSAGES]


def _chunk(value: str) -> str:
    if not CHUNK.match(value) or value in (".", ".."):
        raise argparse.ArgumentTypeError(f"{value!r}: 1-64 characters of [A-Za-z0-9_.-]")
    return value


#: What an agent may publish, declare or answer under its own ``robot/<id>/``: its liveliness
#: token, its info and cmd queryables, its telemetry, events and results, and (simulation) the
#: truth. Not ``measure``: an end-pose measurement is an operator's (the coordinator's
#: ``measure`` command), never a robot's word about itself; nor ``measure_ack``, the
#: coordinator's answer to one.
AGENT_TOPICS = ("alive", "info", "cmd", "telemetry", "event", "result", "truth")


def access_control(fleet: str, robots: list[str]) -> dict:
    """The router's ``access_control`` section.

    Default deny. Every known identity (``coordinator``, ``observer``, ``agent-<id>``) may
    subscribe to and discover ``odocal/**``, query robot status and approved
    parameters, and receive whatever the router forwards; only ``coordinator`` may publish
    parameters, measurements and the answers to them, serve parameters, and query
    ``robot/*/cmd``; ``agent-<id>`` may publish, declare queryables and liveliness tokens, and
    reply, only on the :data:`AGENT_TOPICS` of ``odocal/<fleet>/robot/<id>/``.
    """
    rules = [
        {
            "id": "read",
            "messages": READ_MESSAGES,
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": ["odocal/**"],
        },
        {
            "id": "read-queries",
            "messages": ["query"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": ["odocal/*/robot/*/info", "odocal/*/params/*"],
        },
        {
            "id": "deliver",
            "messages": ALL_MESSAGES,
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": ["odocal/**"],
        },
        {
            "id": "coordinator-publish",
            "messages": ["put"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": [
                "odocal/*/params/**",
                "odocal/*/campaign/*/progress",
                "odocal/*/robot/*/measure",
                "odocal/*/robot/*/measure_ack",
            ],
        },
        {
            "id": "coordinator-serve-params",
            "messages": ["declare_queryable", "reply"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": ["odocal/*/params/**"],
        },
        {
            "id": "coordinator-cmd",
            "messages": ["query"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": ["odocal/*/robot/*/cmd"],
        },
    ]
    identities = ["coordinator", "observer", *(f"agent-{rid}" for rid in robots)]
    subjects = [
        # the known identities, by certificate common name: with client certificates
        # required this is "every client of the CA but the router's own certificate"; were mTLS
        # ever switched off, a client without a certificate has no common name and matches
        # nothing, so the default (deny) applies to everything it sends
        {"id": "authenticated", "cert_common_names": identities},
        {"id": "coordinator", "cert_common_names": ["coordinator"]},
    ]
    policies = [
        {
            "id": "everyone",
            "rules": ["read", "read-queries", "deliver"],
            "subjects": ["authenticated"],
        },
        {
            "id": "coordinator",
            "rules": ["coordinator-publish", "coordinator-serve-params", "coordinator-cmd"],
            "subjects": ["coordinator"],
        },
    ]
    for rid in robots:
        name = f"agent-{rid}"
        rules.append(
            {
                "id": name,
                "messages": ["put", "liveliness_token", "declare_queryable", "reply"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [f"odocal/{fleet}/robot/{rid}/{topic}" for topic in AGENT_TOPICS],
            }
        )
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"id": name, "rules": [name], "subjects": [name]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


_NO_SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def router_config(certs: str, listen: list[str], fleet: str, robots: list[str]) -> dict:
    return {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": []},
        "scouting": _NO_SCOUTING,
        # read-only, local: lets router.py print its real endpoints; remote queries on `@/**`
        # are denied by the access control below (they are not under `odocal/**`)
        "adminspace": {"enabled": True, "permissions": {"read": True, "write": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": f"{certs}/ca.pem",
                    "listen_certificate": f"{certs}/router.pem",
                    "listen_private_key": f"{certs}/router-key.pem",
                    "enable_mtls": True,
                    "close_link_on_expiration": True,
                },
            }
        },
        "access_control": access_control(fleet, robots),
    }


def client_config(certs: str, role: str, router: list[str]) -> dict:
    return {
        "mode": "client",
        "connect": {"endpoints": router},
        "scouting": _NO_SCOUTING,
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": f"{certs}/ca.pem",
                    "connect_certificate": f"{certs}/{role}.pem",
                    "connect_private_key": f"{certs}/{role}-key.pem",
                    "enable_mtls": True,
                    "verify_name_on_connect": True,
                    "close_link_on_expiration": True,
                },
            }
        },
    }


def render(config: dict, what: str, argv: list[str]) -> str:
    head = (
        f"// {what}\n"
        f"// Generated by: python deploy/gen-config.py {' '.join(argv)}\n"
        "// Secured odocal deployment (mutual TLS + Zenoh access control): deploy/README.md\n"
    )
    return head + json.dumps(config, indent=2) + "\n"


def generate(args: argparse.Namespace, argv: list[str]) -> dict[str, str]:
    """File name -> content."""
    files = {
        "router.json5": render(
            router_config(args.certs, args.listen, args.fleet, args.robots),
            f"Zenoh router of fleet '{args.fleet}' (robots: {', '.join(args.robots) or 'none'})",
            argv,
        ),
        "coordinator.json5": render(
            client_config(args.certs, "coordinator", args.router),
            "odocal coordinator (client, certificate CN=coordinator)",
            argv,
        ),
        "observer.json5": render(
            client_config(args.certs, "observer", args.router),
            "read-only observer (client, certificate CN=observer)",
            argv,
        ),
    }
    for rid in args.robots:
        files[f"agent-{rid}.json5"] = render(
            client_config(args.certs, f"agent-{rid}", args.router),
            f"odocal agent of robot {rid} (client, certificate CN=agent-{rid})",
            argv,
        )
    return files


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gen-config.py",
        description="Write router, coordinator, observer and per-robot agent Zenoh "
        "configurations for mutual TLS and access control.",
    )
    p.add_argument("robots", nargs="*", type=_chunk, metavar="ROBOT_ID")
    p.add_argument("--out", "-o", default="deploy/generated", help="output directory")
    p.add_argument(
        "--certs", default="/etc/odocal/certs", help="certificate directory on the machines"
    )
    p.add_argument(
        "--router",
        action="append",
        help="router endpoint the clients dial, repeatable (default tls/router:7447); its "
        "host must be a subjectAltName of router.pem (gen-certs.sh -s)",
    )
    p.add_argument(
        "--listen", action="append", help="router listen endpoint (default tls/0.0.0.0:7447)"
    )
    p.add_argument("--fleet", type=_chunk, default="default", help="fleet (default: default)")
    p.add_argument("--stdout", action="store_true", help="print instead of writing files")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.router = args.router or ["tls/router:7447"]
    args.listen = args.listen or ["tls/0.0.0.0:7447"]
    for ep in args.router + args.listen:
        if not ep.startswith("tls/"):
            print(f"gen-config.py: {ep!r}: only tls/ endpoints are secured", file=sys.stderr)
            return 2
    if len(set(args.robots)) != len(args.robots):
        print("gen-config.py: a robot id is given twice", file=sys.stderr)
        return 2
    files = generate(args, argv)
    if args.stdout:
        for name, text in files.items():
            print(f"==> {name} <==\n{text}")
        return 0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (out / name).write_text(text)
        print(out / name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
