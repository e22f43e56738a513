#!/usr/bin/env python3
"""Make the per-UAV upload keys of a fleet: a keyring for the server, a key for each UAV.

    scripts/feddpr keys --uavs 10 --out keys/

writes keys/server_keyring.json (every key; the server node's ``keyring`` parameter) and
keys/uav_<j>.key (UAV j's key alone; the agents' ``keys_dir`` parameter), owner-only. Give
each vehicle its own key file and the server the keyring; then

    scripts/feddpr train --keys keys/

signs every upload and the server refuses unsigned ones, or ones signed with another UAV's
key (feddpr_core/credentials.py). Existing keys are kept unless --replace is given.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from feddpr_core.credentials import KEYRING_FILE, generate_keys, write_keys

    parser = argparse.ArgumentParser(prog="scripts/feddpr keys",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--uavs", type=int, required=True, help="UAVs of the fleet (1..N)")
    parser.add_argument("--out", type=Path, required=True, help="directory for the keys")
    parser.add_argument("--replace", action="store_true",
                        help="replace keys already in --out (the old ones stop working)")
    args = parser.parse_args(argv)
    if args.uavs < 1:
        parser.error("--uavs must be >= 1")
    if (args.out / KEYRING_FILE).exists() and not args.replace:
        print(f"feddpr keys: {args.out / KEYRING_FILE} exists; keeping it (--replace makes "
              "new keys)", file=sys.stderr)
        return 1
    keyring = write_keys(args.out, generate_keys(args.uavs))
    print(f"feddpr keys: {args.uavs} UAV keys in {args.out} (uav_1.key .. uav_{args.uavs}.key) "
          f"and the server's keyring {keyring}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
