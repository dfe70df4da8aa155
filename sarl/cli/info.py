"""`sarl schema` and `sarl tasks`: what the wire carries and what the task catalog holds."""

from __future__ import annotations

import json
import sys


def add_parsers(sub) -> None:
    p = sub.add_parser("schema", help="print the JSON Schema of every wire message and the key space")
    p.add_argument("name", nargs="?", help="only this message")
    p.add_argument("--markdown", action="store_true", help="instead: the key table as markdown (as in the README)")
    p.set_defaults(func=schema)

    from services.world_control.tasks import ALL_FAMILIES, DEFAULT_FAMILY

    p = sub.add_parser("tasks", help="print the task catalog with each task's measured motion signature")
    p.add_argument("--count", type=int, default=8, help="tasks to list; 1-5 are the paper's (default: 8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampled family (default: 0)")
    p.add_argument(
        "--family", default=DEFAULT_FAMILY, choices=ALL_FAMILIES, help="sampled family (default: %(default)s)"
    )
    p.set_defaults(func=tasks)


def schema(args, parser) -> int:
    from schemas.keys import contract, markdown_table

    if args.markdown:
        print(markdown_table())
        return 0
    doc = contract()
    if args.name:
        if args.name not in doc["messages"]:
            print(f"unknown message {args.name!r}; one of {', '.join(doc['messages'])}", file=sys.stderr)
            return 2
        doc = doc["messages"][args.name]
    print(json.dumps(doc, indent=2))
    return 0


def tasks(args, parser) -> int:
    from sarl.tables import print_catalog

    print_catalog(args.count, args.seed, args.family)
    return 0
