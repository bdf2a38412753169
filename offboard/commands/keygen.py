"""``fqlsni keygen FILE``: create a MAVLink 2 signing key file (docs/security.md)."""

from __future__ import annotations

import sys


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "keygen", help="create a MAVLink 2 signing key file (32 random bytes, hex, mode 0600)",
        description="Write a new MAVLink 2 signing secret to FILE: 64 hexadecimal characters "
                    "on one line, mode 0600. Give it to the vehicle with `fqlsni provision` and "
                    "to the agent with --signing-key FILE.")
    p.add_argument("file", metavar="FILE", help="the key file to create")
    p.add_argument("--force", action="store_true", help="replace an existing key file")
    p.set_defaults(func=run)


def run(args) -> int:
    from sitl_bridge.signing import SigningKeyError, generate_key, write_key

    try:
        write_key(args.file, generate_key(), overwrite=args.force)
    except SigningKeyError as exc:
        print(f"fqlsni keygen: {exc}", file=sys.stderr)
        return 2
    print(f"wrote a new signing key to {args.file} (mode 0600). Keep it secret; provision the "
          f"vehicle over a trusted link: fqlsni provision --connect URL --signing-key {args.file}")
    return 0
