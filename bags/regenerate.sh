#!/usr/bin/env bash
# Regenerate the bundled regression bags (see bags/README.md for what each holds).
#   bags/regenerate.sh            # both
#   bags/regenerate.sh tunnel     # one
# Needs the venv (make venv). Deterministic: the same simulator and scenario files give the same
# message payloads. `minebl sim-bag` runs the same function (minebl_ros.bag.simbag.write_sim_bag).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# shellcheck source=/dev/null
source scripts/env.sh

# 3 frames/s for 4 s from scenario time 2 s (standing at the dock until 3 s, then driving), chunks
# at zstd level 19: 12 frames of 848x480 colour + depth + infrared fit in 15 MB.
ARGS=(--seconds 4 --rate 3 --start 2 --zstd-level 19 --quiet)

make_bag() { # name seed
  rm -rf "bags/$1"
  python -m minebl_ros.bag.simbag "bags/$1" --scenario "$1" --seed "$2" "${ARGS[@]}"
}

for name in "${@:-corridor tunnel}"; do
  for n in $name; do
    case "$n" in
      corridor) make_bag corridor 21 ;;
      tunnel) make_bag tunnel 31 ;;
      *) echo "unknown bag '$n' (known: corridor tunnel)" >&2; exit 2 ;;
    esac
  done
done
