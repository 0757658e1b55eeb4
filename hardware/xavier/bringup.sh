#!/usr/bin/env bash
# Xavier bring-up for minequad (run once on the robot, as root: sudo hardware/xavier/bringup.sh).
# Cannot be run on the development machine. Steps, each safe to repeat:
#   1. power mode MAXN and pinned clocks (nvpmodel, jetson_clocks)
#   2. udev rules (hardware/udev/99-minequad.rules), the robot user in dialout/video/plugdev
#   3. network: netplan for the sensor subnet, a large UDP receive buffer for the Ouster
#   4. a Python 3.11 venv with minequad and the robot's dependencies
#   5. the launch manager's systemd unit (runs as ROBOT_USER from the clone, default /opt/minequad)
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
# the unit (hardware/systemd/minequad-launch.service) runs as this user from /opt/minequad
ROBOT_USER="${ROBOT_USER:-minequad}"
[[ $EUID -eq 0 ]] || { echo "run as root (sudo $0)" >&2; exit 1; }
[[ "$REPO" == /opt/minequad ]] || echo "note: the unit expects the clone at /opt/minequad, this one is $REPO" \
    "(override WorkingDirectory and MINEQUAD_VENV with systemctl edit minequad-launch)" >&2
id -u "$ROBOT_USER" > /dev/null 2>&1 || useradd --system --user-group --home-dir "$REPO" "$ROBOT_USER"
chown -R "$ROBOT_USER:$ROBOT_USER" "$REPO"

echo "== 1. power: MAXN, clocks at maximum"
nvpmodel -m 0            # MAXN on the AGX Xavier (nvpmodel -q shows the mode)
jetson_clocks            # not persistent: the launch manager's unit runs it again at boot

echo "== 2. udev rules, groups"
install -m 0644 "$REPO/hardware/udev/99-minequad.rules" /etc/udev/rules.d/99-minequad.rules
udevadm control --reload-rules && udevadm trigger
usermod -aG dialout,video,plugdev "$ROBOT_USER"
install -d -m 0755 /etc/minequad/zed   # put the ZED Mini's SN<serial>.conf here as SN.conf

echo "== 3. network"
install -m 0600 "$REPO/hardware/network/60-minequad.yaml" /etc/netplan/60-minequad.yaml
netplan apply
printf 'net.core.rmem_max = 16777216\nnet.core.rmem_default = 8388608\n' > /etc/sysctl.d/60-minequad.conf
sysctl --system > /dev/null

echo "== 4. Python venv"
# JetPack 5 (the last for the AGX Xavier) is Ubuntu 20.04 with Python 3.8; minequad needs 3.11
# (deadsnakes: apt install python3.11 python3.11-venv python3.11-dev).
PY="${PYTHON:-python3.11}"
command -v "$PY" > /dev/null || { echo "$PY not found: install Python 3.11 first" >&2; exit 1; }
sudo -u "$ROBOT_USER" "$PY" -m venv "$REPO/.venv"
PIP="$REPO/.venv/bin/pip"
sudo -u "$ROBOT_USER" "$PIP" install -q --upgrade pip
# torch: the GPU build for Jetson is NVIDIA's wheel for the installed JetPack (see hardware/README.md);
# give its path in TORCH_WHEEL. Without it the generic aarch64 CPU wheel is installed.
sudo -u "$ROBOT_USER" "$PIP" install -q "${TORCH_WHEEL:-torch==2.13.0}"
# minequad and its dependencies (embreex, the simulator's ray caster, is x86-only and skipped here)
sudo -u "$ROBOT_USER" "$PIP" install -q -e "$REPO"

echo "== 5. launch manager unit"
install -m 0644 "$REPO/hardware/systemd/minequad-launch.service" /etc/systemd/system/minequad-launch.service
systemctl daemon-reload
systemctl enable minequad-launch.service

echo "== done. Next: copy the ZED calibration and the operator token (/etc/minequad/), check the devices:"
echo "   sudo -u $ROBOT_USER $REPO/.venv/bin/minequad hardware check --config $REPO/configs/hardware.yaml"
echo "   then: systemctl start minequad-launch"
