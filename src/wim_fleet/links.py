"""Zenoh session configurations of a WIM network: TLS on every link, mutual TLS
(every peer shows a certificate of the network's CA), and the router's access
control, which lets the holder of ``CN=<site_id>`` write only its own keys.

Key space (one site ``S``)::

    wim/fleet/S/head            put by S: its newest journal sequence (a heartbeat)
    wim/fleet/S/journal         queryable of S: ``?after=N;limit=M`` -> journal entries
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from wim_fleet.certs import CertFiles

ROOT = "wim/fleet"


def head_key(site_id: str) -> str:
    return f"{ROOT}/{site_id}/head"


def journal_key(site_id: str) -> str:
    return f"{ROOT}/{site_id}/journal"


def site_of_key(key: str) -> str | None:
    """The site id of a key ``wim/fleet/<site>/...``, or None when it is not one."""
    parts = key.split("/")
    if len(parts) < 4 or "/".join(parts[:2]) != ROOT or not parts[2]:
        return None
    return parts[2]


def _tls(files: CertFiles, *, listen: bool) -> dict[str, Any]:
    tls: dict[str, Any] = {
        "root_ca_certificate": str(files.ca),
        "enable_mtls": True,
        "verify_name_on_connect": True,
        "connect_private_key": str(files.key),
        "connect_certificate": str(files.cert),
    }
    if listen:
        tls["listen_private_key"] = str(files.key)
        tls["listen_certificate"] = str(files.cert)
    return tls


def _access_control(site_ids: Sequence[str]) -> dict[str, Any]:
    """Default deny; the holder of ``CN=<site>`` may publish its head, declare and
    answer its journal's queryable and receive the central's queries, all under
    ``wim/fleet/<site>/**`` only. The central is the router itself: its own
    session is local and not filtered."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for s in site_ids:
        rules.append({
            "id": f"site {s}", "permission": "allow", "flows": ["ingress", "egress"],
            "messages": ["put", "declare_queryable", "reply", "query"],
            "key_exprs": [f"{ROOT}/{s}/**"],
        })
        subjects.append({"id": f"site {s}", "cert_common_names": [s]})
        policies.append({"rules": [f"site {s}"], "subjects": [f"site {s}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def router_config(files: CertFiles, listen: str, site_ids: Sequence[str]) -> Any:
    """The router's config: listens on ``listen`` (``tls/host:port`` only: a
    plain TCP or UDP endpoint is never opened), mutual TLS, access control."""
    import zenoh

    if not listen.startswith("tls/"):
        raise ValueError(f"listen must be a tls/ endpoint, got {listen!r}")
    doc = {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": _tls(files, listen=True)}},
        "access_control": _access_control(site_ids),
    }
    return zenoh.Config.from_json5(json.dumps(doc))


def client_config(files: CertFiles, connect: str, *, retry: bool = True) -> Any:
    """A site's session connecting to the central's router at ``connect``: a peer that
    listens nowhere (not a zenoh client, which cannot open while the router is away;
    a site must start while its link is down).

    ``retry``: open at once and keep connecting in the background; without it, opening
    fails when the router refuses or cannot be reached within 2 s.
    """
    import zenoh

    doc: dict[str, Any] = {
        "mode": "peer",
        "connect": {"endpoints": [connect], "timeout_ms": 1000 if retry else 2000,
                    "exit_on_failure": not retry},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": _tls(files, listen=False)}},
    }
    return zenoh.Config.from_json5(json.dumps(doc))
