#!/usr/bin/env bash
# Install msd700d as a systemd service on Raspberry Pi OS (Debian 12, aarch64 or armv7).
#
#   sudo tools/install-pi.sh            install or upgrade from this checkout
#   sudo tools/install-pi.sh --uninstall  remove the service, venv, unit and rules
#                                        (keeps /etc/msd700d and /var/lib/msd700d)
#
# What it does: a system user `msd700d` (groups msd700d, dialout); a venv in
# /opt/msd700d/venv with this package; the unit in /etc/systemd/system; the udev rules
# in /etc/udev/rules.d; /etc/msd700d/msd700d.toml from config/msd700d.toml (not
# overwritten if present); then enables and starts the service.
#
# armv7 (32-bit Pi OS): PyPI has no pyproj wheel for armv7 and building PROJ from source
# on a Pi takes hours, so the venv is made with --system-site-packages over Debian's
# python3-pyproj and python3-numpy (apt), and pip installs the rest.
set -euo pipefail

PREFIX=/opt/msd700d
VENV=$PREFIX/venv
UNIT=/etc/systemd/system/msd700d.service
RULES=/etc/udev/rules.d/99-msd700d.rules
CONF_DIR=/etc/msd700d
SRC=$(cd "$(dirname "$0")/.." && pwd)

die() { echo "install-pi: $*" >&2; exit 1; }
[ "$(id -u)" -eq 0 ] || die "run as root (sudo)"

if [ "${1:-}" = "--uninstall" ]; then
    systemctl disable --now msd700d.service 2>/dev/null || true
    rm -f "$UNIT" "$RULES"
    systemctl daemon-reload
    udevadm control --reload 2>/dev/null || true
    rm -rf "$PREFIX" /etc/systemd/system/msd700d.service.d/10-proj-data.conf
    echo "msd700d removed; kept: config in $CONF_DIR, logs in /var/lib/msd700d and the"
    echo "msd700d user and group (userdel msd700d; groupdel msd700d to remove them)."
    exit 0
fi

arch=$(uname -m)
# gcc and the headers build the compiled filter core (without them pip falls back to the
# pure-Python core, ~100x slower per step but correct).
apt_pkgs=(python3-venv python3-pip python3-dev gcc)
venv_flags=()
if [ "$arch" = "armv7l" ] || [ "$arch" = "armv6l" ]; then
    apt_pkgs+=(python3-pyproj python3-numpy)
    venv_flags+=(--system-site-packages)
fi
if command -v apt-get >/dev/null; then
    apt-get install -y --no-install-recommends "${apt_pkgs[@]}"
fi

getent group msd700d >/dev/null || groupadd --system msd700d
id -u msd700d >/dev/null 2>&1 || useradd --system --gid msd700d --groups dialout \
    --home-dir /var/lib/msd700d --no-create-home --shell /usr/sbin/nologin msd700d
usermod -a -G dialout msd700d

mkdir -p "$PREFIX"
python3 -m venv "${venv_flags[@]}" "$VENV"
"$VENV/bin/pip" install --upgrade pip >/dev/null
"$VENV/bin/pip" install "$SRC"
mkdir -p "$PREFIX/share"
rm -rf "$PREFIX/share/docs" && cp -r "$SRC/docs" "$PREFIX/share/docs"

install -d -m 0755 "$CONF_DIR"
if [ ! -f "$CONF_DIR/msd700d.toml" ]; then
    sed -e 's#^dir = ""#dir = "/var/lib/msd700d/logs"#' \
        -e 's#^group = ""#group = "msd700d"#' \
        "$SRC/config/msd700d.toml" > "$CONF_DIR/msd700d.toml"
    chmod 0640 "$CONF_DIR/msd700d.toml"
    chgrp msd700d "$CONF_DIR/msd700d.toml"
fi
"$VENV/bin/msd700d" check-config "$CONF_DIR/msd700d.toml"

install -m 0644 "$SRC/systemd/msd700d.service" "$UNIT"
install -d -m 0755 "$(dirname "$RULES")"
install -m 0644 "$SRC/systemd/99-msd700d.rules" "$RULES"
if [ ${#venv_flags[@]} -gt 0 ]; then
    # Debian's pyproj looks for its data in /usr/share/proj; say so, or it warns at start.
    install -d -m 0755 /etc/systemd/system/msd700d.service.d
    printf '[Service]\nEnvironment=PROJ_DATA=/usr/share/proj\n' \
        > /etc/systemd/system/msd700d.service.d/10-proj-data.conf
fi
udevadm control --reload 2>/dev/null || true
udevadm trigger --subsystem-match=tty 2>/dev/null || true
systemctl daemon-reload
systemctl enable msd700d.service
systemctl restart msd700d.service   # an upgrade must run the new code
echo "msd700d installed and started. Operators: add yourself to group msd700d to use"
echo "msd700ctl (sudo usermod -a -G msd700d \$USER), then: $VENV/bin/msd700ctl status"
