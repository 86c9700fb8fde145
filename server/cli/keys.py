"""``navtiles keys create|revoke|list``: API keys in the data directory's database."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from server.cli.base import settings_from


def cmd_keys_create(args: argparse.Namespace) -> int:
    from server.auth import create_key
    from server.db import open_database

    settings = settings_from(args)
    db = open_database(settings)
    db.migrate()
    with db.transaction() as conn:
        key, identity = create_key(conn, args.role, sensor_ids=args.sensor, label=args.label)
    if args.json:
        print(json.dumps({"key": key, **identity.model_dump()}))
    else:
        print(key)
    return 0


def cmd_keys_revoke(args: argparse.Namespace) -> int:
    from server.auth import revoke_key
    from server.db import open_database

    db = open_database(settings_from(args))
    db.migrate()
    with db.transaction() as conn:
        key_id, was_active = revoke_key(conn, args.key)
    if args.json:
        print(json.dumps({"id": key_id, "revoked": True, "was_active": was_active}))
    else:
        print(f"{key_id} revoked" if was_active else f"{key_id} was already revoked")
    return 0


def cmd_keys_list(args: argparse.Namespace) -> int:
    from server.auth import list_keys
    from server.db import open_database

    db = open_database(settings_from(args))
    db.migrate()
    with db.connect() as conn:
        keys = list_keys(conn)
    if args.json:
        print(json.dumps({"keys": keys}))
        return 0
    for k in keys:
        state = f"revoked {k['revoked_at']}" if k["revoked_at"] else "active"
        sensors = f" sensors={','.join(k['sensor_ids'])}" if k["sensor_ids"] else ""
        label = f" label={k['label']!r}" if k["label"] else ""
        print(f"{k['id']}  {k['role']:<8} {state}  created {k['created_at']}{sensors}{label}")
    return 0


def add_parsers(sub) -> None:
    k = sub.add_parser("keys", help="manage API keys")
    ksub = k.add_subparsers(dest="keys_command", required=True)
    kc = ksub.add_parser("create", help="print a new API key")
    kc.add_argument("--role", required=True, choices=["admin", "operator", "ingest"])
    kc.add_argument("--sensor", action="append", default=[], help="sensor id an ingest key may report for (repeatable)")
    kc.add_argument("--label")
    kc.add_argument("--data-dir", type=Path)
    kc.add_argument("--json", action="store_true")
    kc.set_defaults(func=cmd_keys_create)
    kr = ksub.add_parser("revoke", help="revoke a key at once (every process refuses it on its next request)")
    kr.add_argument("key", metavar="KEY_ID_OR_KEY", help="the key's id (keys list, keys create --json) or the key")
    kr.add_argument("--data-dir", type=Path)
    kr.add_argument("--json", action="store_true")
    kr.set_defaults(func=cmd_keys_revoke)
    kl = ksub.add_parser("list", help="list the stored keys (ids, roles, sensors; never the keys)")
    kl.add_argument("--data-dir", type=Path)
    kl.add_argument("--json", action="store_true")
    kl.set_defaults(func=cmd_keys_list)
