"""The attack suite as a table: every case of tests/test_attack_suite.py flown once, expected
vs measured, with the RMSE against a clean flight of the same seed (docs/security.md).

    python benchmarks/attack_suite.py [--cases NAME ...] [--markdown]

Each case: the built-in simulator at speed 3 and `fqlsni fly square --track-scale 0.5` as
processes, a second process attacking over loopback UDP (tests/attacker.py). Prints one row
per case: status and exit code, the RMSE ratio to the clean flight, what was sent, and what
was counted where (agent: pose gate, pose source, vehicle link; simulator: its receive policy).
About 10 s per case on 2 cores.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.attack_rig import fly  # noqa: E402
from tests.test_attack_suite import EXPECTED, EXPECTED_SIGNED, FLOOD_RATE_HZ, IN_PATH  # noqa: E402

UNSIGNED_IN_PATH = {
    "in_path_commands_no_signing": (IN_PATH + ["--inject", "commands", "--sysid", "250"], {},
                                    "attack succeeds (PX4 v1.15 without signing): forced disarm obeyed; "
                                    "the run says failsafe, exit 4"),
    "in_path_commands_allow_list": (IN_PATH + ["--inject", "commands", "--sysid", "250"],
                                    {"allow_sysids": (245,)}, "dropped by --allow-sysid 245; completed"),
}


def _counts(f) -> str:
    parts = []
    for port, reasons in f.summary.get("rejections", {}).items():
        r = {k: v for k, v in reasons.items() if v and k != "acquiring"}
        if r:
            parts.append(f"{port.split(' ')[0]} {r}")
    sim = {k: v for k, v in (f.sim_stats.get("rx", {}).get("rejected") or {}).items() if v}
    if sim:
        parts.append(f"simulator {sim}")
    return "; ".join(parts) or "-"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="*", default=None)
    p.add_argument("--markdown", action="store_true", help="print the docs table")
    a = p.parse_args()
    from sitl_bridge.signing import generate_key, write_key

    tmp = Path(tempfile.mkdtemp(prefix="attack-suite-"))
    key, wrong = tmp / "vehicle.key", tmp / "wrong.key"
    write_key(key, generate_key())
    write_key(wrong, generate_key())
    t0 = time.monotonic()
    clean = fly(tmp / "clean")
    clean_mitm = fly(tmp / "clean_mitm", mitm=["--delay", "1.5", "--duration", "0"])  # the mitm cases' reference
    # the link-mitm cases' references: through the same vehicle-link proxy, forging nothing
    link_proxy = ["--delay", "1.5", "--duration", "0"]
    clean_link = fly(tmp / "clean_link", link_mitm=link_proxy)
    clean_signed = fly(tmp / "clean_signed", link_mitm=link_proxy, key=str(key))
    print(f"clean flight: {clean.summary['status']}, RMSE {clean.rmse_m * 1e3:.2f} mm; through the pose proxy: "
          f"{clean_mitm.rmse_m * 1e3:.2f} mm; through the link proxy: {clean_link.rmse_m * 1e3:.2f} mm, "
          f"signed: {clean_signed.summary['status']}, RMSE {clean_signed.rmse_m * 1e3:.2f} mm", flush=True)
    rows = []
    cases = []
    for name, (attack, mitm, _, expect) in EXPECTED.items():
        if name == "fuzz_flood":  # the rate the issue measured (the suite uses less, see there)
            attack = [("5000" if x == FLOOD_RATE_HZ else x) for x in attack]
            attack = [("3" if (i and attack[i - 1] == "--duration") else x) for i, x in enumerate(attack)]
        cases.append((name, "off", expect, dict(attack=attack, mitm=mitm), clean_mitm if mitm else clean))
    for name, (link, _, expect) in EXPECTED_SIGNED.items():
        link = [x.replace("{wrong_key}", str(wrong)) for x in link]
        cases.append((name, "on", expect, dict(link_mitm=link, key=str(key)), clean_signed))
    for name, (link, sim, expect) in UNSIGNED_IN_PATH.items():
        cases.append((name, "off", expect, dict(link_mitm=link, sim=sim), clean_link))
    for name, signing, expect, kw, ref in cases:
        if a.cases and name not in a.cases:
            continue
        attack = kw.pop("attack", None)
        f = fly(tmp / name, attack, **kw)
        ratio = f.rmse_m / ref.rmse_m if f.summary.get("metrics") else float("nan")
        sent = f.attacker.get("sent", 0) or f.attacker.get("forged", 0) or (
            f.attacker.get("injected", 0) + f.attacker.get("replayed", 0))
        rows.append((name, signing, expect, f"{f.summary['status']} ({f.rc})", ratio, sent, _counts(f)))
        print(f"{name:32s} signing {signing:3s} {f.summary['status']:12s} exit {f.rc:3d} RMSE x{ratio:5.2f} "
              f"sent {sent:6d}  {_counts(f)}", flush=True)
    print(f"{len(rows)} cases in {time.monotonic() - t0:.0f} s")
    if a.markdown:
        print("\n| case | signing | expected | measured | RMSE / clean | attack frames | counted |")
        print("|---|---|---|---|---|---|---|")
        for name, signing, expect, status, ratio, sent, counts in rows:
            print(f"| `{name}` | {signing} | {expect} | {status} | {ratio:.2f} | {sent} | {counts} |")


if __name__ == "__main__":
    main()
