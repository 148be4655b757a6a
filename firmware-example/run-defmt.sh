#!/usr/bin/env bash
# The firmware with defmt logging: builds with `--features defmt`, runs it in QEMU and decodes
# the defmt frames from semihosting stdout with defmt-print (`cargo install defmt-print`).
# Exits with the firmware's exit code (0 = every check passed).
set -euo pipefail
cd "$(dirname "$0")"
command -v defmt-print >/dev/null || { echo "defmt-print not found: cargo install defmt-print" >&2; exit 2; }
cargo build --release --features defmt
target_dir=${CARGO_TARGET_DIR:-target}
case $target_dir in /*) ;; *) target_dir=$PWD/$target_dir ;; esac
elf=$target_dir/thumbv7em-none-eabihf/release/gravcal-firmware-example
set +e
timeout 60 qemu-system-arm -machine netduinoplus2 -nographic -icount shift=0 \
    -semihosting-config enable=on,target=native -kernel "$elf" \
    | defmt-print -e "$elf" --log-format "{s}" stdin
rc=${PIPESTATUS[0]}
exit "$rc"
