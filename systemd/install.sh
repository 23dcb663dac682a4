#!/usr/bin/env bash
# Install tailrightd on the Raspberry Pi (run as root from a checkout of the repository).
# Robot side only: the venv gets numpy, python-can, pyserial, pymavlink, pyyaml and mcap.
set -euo pipefail
src=$(cd "$(dirname "$0")/.." && pwd)
prefix=/opt/tailright

[ "$(id -u)" -eq 0 ] || { echo "install.sh: run as root (sudo $0)" >&2; exit 1; }
command -v python3 >/dev/null || { echo "install.sh: python3 (>= 3.11) is required" >&2; exit 1; }

install -d -m 0755 "$prefix"
python3 -m venv "$prefix/venv"
"$prefix/venv/bin/pip" install --upgrade pip
"$prefix/venv/bin/pip" install "$src"
install -m 0644 "$src/README.md" "$prefix/README.md"

install -m 0644 "$src/systemd/tailright.sysusers" /usr/lib/sysusers.d/tailright.conf
install -m 0644 "$src/systemd/tailright.tmpfiles" /usr/lib/tmpfiles.d/tailright.conf
systemd-sysusers tailright.conf
systemd-tmpfiles --create tailright.conf

# Configuration: keep a site's edited files, add what is new.
cp -rn "$src/firmware_cfg/." /etc/tailright/

install -m 0644 "$src/systemd/80-tailright-can0.network" /etc/systemd/network/80-tailright-can0.network
install -m 0644 "$src/systemd/tailright.service" /etc/systemd/system/tailright.service
systemctl enable --now systemd-networkd
systemctl daemon-reload
systemctl enable tailright.service
echo "installed; start with: systemctl start tailright (logs: journalctl -u tailright)"
