"""``fqlsni provision``: give a vehicle a MAVLink 2 signing key with SETUP_SIGNING.

Over a trusted link only (USB, a cable, an isolated network): SETUP_SIGNING carries the
secret in clear. Exit codes: 0 the vehicle took the key, 1 it did not, 2 bad input or no
connection.
"""

from __future__ import annotations

import sys


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "provision", help="send a signing key to the vehicle (SETUP_SIGNING; trusted link only)",
        description="Send the key in FILE to the vehicle with MAVLink SETUP_SIGNING, then check "
                    "that the vehicle signs with it and answers frames signed with it. The secret "
                    "travels in clear: do this over a trusted link only (USB, a cable). A vehicle "
                    "that already has a key takes a new one only when the request is signed with "
                    "the current key (--current-key), and never while armed.")
    p.add_argument("--connect", metavar="URL", required=True,
                   help="vehicle link, e.g. serial:///dev/ttyACM0:57600 or udpin://0.0.0.0:14540")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--signing-key", metavar="FILE", help="the new key file (fqlsni keygen FILE)")
    g.add_argument("--disable", action="store_true",
                   help="turn signing off on the vehicle (needs --current-key)")
    p.add_argument("--current-key", metavar="FILE",
                   help="the key the vehicle has now (to change or disable it)")
    p.add_argument("--timeout", metavar="S", type=float, default=5.0,
                   help="seconds to wait for the vehicle at each step (default 5)")
    p.set_defaults(func=run)


def _fail(msg: str) -> int:
    print(f"fqlsni provision: {msg}", file=sys.stderr)
    return 2


def run(args) -> int:
    from sitl_bridge.provisioning import provision
    from sitl_bridge.signing import SigningKeyError, load_key
    from sitl_bridge.urls import parse_url

    try:
        parse_url(args.connect)
        key = None if args.disable else load_key(args.signing_key)
        current = load_key(args.current_key) if args.current_key else None
    except (SigningKeyError, ValueError) as exc:
        return _fail(str(exc))
    if args.disable and current is None:
        return _fail("--disable needs --current-key FILE: PX4 only disables signing on a "
                     "SETUP_SIGNING signed with the current key")
    if not 0 < args.timeout <= 120:
        return _fail(f"--timeout must be in (0, 120] s, got {args.timeout:g}")
    if key is not None and key == current:
        return _fail("the new key is the current key: nothing to change")
    try:
        result = provision(args.connect, key, current_key=current, timeout_s=args.timeout)
    except (OSError, ValueError) as exc:
        return _fail(str(exc))
    if not result.ok and result.attempts == 0 and result.target == (0, 0):
        return _fail(result.message)
    where = f"vehicle {result.target[0]}/{result.target[1]} on {args.connect}"
    print(f"{where}: {result.message}")
    return 0 if result.ok else 1
