#!/usr/bin/env bash
# Build the local base images from Debian's packages, for machines without an image registry.
#
#   gabortex-base:bookworm   minimal bookworm (debootstrap --variant=minbase) + python3, venv
#   gabortex-nginx:bookworm  the same + nginx-light (the load balancer of the `lb` profile)
#   gabortex-redis:bookworm  the same + redis-server (the shared job store of the `lb` profile)
#
# Both are `docker import`ed from a tarred root file system, so nothing is pulled. An image
# that already exists is kept (FORCE=1 rebuilds). Needs root and debootstrap.
set -euo pipefail

MIRROR=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
SUITE=${DEBIAN_SUITE:-bookworm}
BASE_TAG=${BASE_TAG:-gabortex-base:$SUITE}
NGINX_TAG=${NGINX_TAG:-gabortex-nginx:$SUITE}
REDIS_TAG=${REDIS_TAG:-gabortex-redis:$SUITE}
WORK=${BASE_WORKDIR:-/var/tmp/gabortex-rootfs}

have_image() { [[ -z "${FORCE:-}" ]] && docker image inspect "$1" >/dev/null 2>&1; }

if have_image "$BASE_TAG" && have_image "$NGINX_TAG" && have_image "$REDIS_TAG"; then
    echo "build-base: $BASE_TAG, $NGINX_TAG and $REDIS_TAG exist (FORCE=1 rebuilds)"
    exit 0
fi
if [[ $EUID -ne 0 ]]; then
    sudo -n true 2>/dev/null && exec sudo -n -E bash "$0" "$@"
    echo "build-base: debootstrap needs root (or password-less sudo)" >&2
    exit 2
fi
if ! command -v debootstrap >/dev/null; then
    command -v apt-get >/dev/null || { echo "build-base: needs debootstrap" >&2; exit 2; }
    apt-get install -y -q debootstrap >/dev/null || { apt-get update -q && apt-get install -y -q debootstrap; }
fi

# shrink a root file system: no apt lists/caches, docs, man pages, locales but C
slim() {
    local root=$1
    chroot "$root" apt-get clean
    rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/var/cache/debconf/*-old \
        "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/info/* \
        "$root"/usr/share/lintian "$root"/usr/share/locale/* "$root"/var/log/*.log \
        "$root"/var/log/apt/* "$root"/tmp/* "$root"/root/.cache
    find "$root"/usr/lib/python3* -name __pycache__ -prune -exec rm -rf {} +
    # keep the copyright files out too, but leave dpkg's database intact
}

# run apt-get inside a root file system with the host's resolver; no service starts
chroot_apt() {
    local root=$1; shift
    cp /etc/resolv.conf "$root"/etc/resolv.conf
    printf '#!/bin/sh\nexit 101\n' > "$root"/usr/sbin/policy-rc.d
    chmod +x "$root"/usr/sbin/policy-rc.d
    mount -t proc proc "$root"/proc
    trap 'umount "'"$root"'/proc" 2>/dev/null || true' RETURN
    DEBIAN_FRONTEND=noninteractive chroot "$root" "$@"
    rm -f "$root"/usr/sbin/policy-rc.d
    : > "$root"/etc/resolv.conf
}

import_rootfs() {
    local root=$1 tag=$2
    tar --numeric-owner -C "$root" -c . | docker import \
        --change 'ENV LANG=C.UTF-8 PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'CMD ["/bin/bash"]' - "$tag"
    echo "build-base: imported $tag ($(docker image inspect -f '{{.Size}}' "$tag" | numfmt --to=iec))"
}

t0=$(date +%s)
rm -rf "$WORK"
mkdir -p "$WORK"
# dpkg excludes: documentation and locales are never unpacked
mkdir -p "$WORK/base/etc/dpkg/dpkg.cfg.d"
cat > "$WORK/base/etc/dpkg/dpkg.cfg.d/01-slim" <<'CFG'
path-exclude=/usr/share/doc/*
path-exclude=/usr/share/man/*
path-exclude=/usr/share/info/*
path-exclude=/usr/share/locale/*
path-exclude=/usr/share/lintian/*
CFG
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates \
    "$SUITE" "$WORK/base" "$MIRROR"
# apt: never keep downloaded packages, never install recommends
cat > "$WORK/base/etc/apt/apt.conf.d/01-slim" <<'CFG'
APT::Install-Recommends "false";
APT::Install-Suggests "false";
Binary::apt::APT::Keep-Downloaded-Packages "false";
CFG
cp -a "$WORK/base" "$WORK/nginx"
cp -a "$WORK/base" "$WORK/redis"
slim "$WORK/base"
import_rootfs "$WORK/base" "$BASE_TAG"

chroot_apt "$WORK/nginx" apt-get install -y -q nginx-light
slim "$WORK/nginx"
# log to the container's stdout/stderr
ln -sf /dev/stdout "$WORK/nginx/var/log/nginx/access.log"
ln -sf /dev/stderr "$WORK/nginx/var/log/nginx/error.log"
import_rootfs "$WORK/nginx" "$NGINX_TAG"

chroot_apt "$WORK/redis" apt-get install -y -q redis-server
slim "$WORK/redis"
import_rootfs "$WORK/redis" "$REDIS_TAG"

rm -rf "$WORK"
echo "build-base: done in $(( $(date +%s) - t0 )) s"
