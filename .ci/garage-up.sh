#!/usr/bin/env bash
# A one-node Garage (an S3-compatible object store, crates.io `garage`) on 127.0.0.1 for
# tests/remote.rs. Builds Garage once outside the clone (cargo install into
# $HANGAR_TOOLS, default /opt/hangar-tools: ~14 minutes on 2 cores, then reused), writes
# its config under $HANGAR_GARAGE_DIR (default /var/lib/hangar-garage), starts the
# server unless it is already answering, assigns the layout, imports a fixed test key and
# creates the bucket. Idempotent.
#
# Prints the variables the tests read, as `export NAME=value` lines, on stdout.
set -euo pipefail

log() { echo "garage-up: $*" >&2; }
die() {
    log "error: $*"
    [ -f "$dir/garage.log" ] && tail -n 20 "$dir/garage.log" >&2
    exit 1
}

version=2.5.0
tools="${HANGAR_TOOLS:-/opt/hangar-tools}"
bin="$tools/garage-$version/bin/garage"
dir="${HANGAR_GARAGE_DIR:-/var/lib/hangar-garage}"
s3_port=3900
rpc_port=3901
admin_port=3903
# Test credentials only: this server listens on loopback and holds test data.
key_id=GK0123456789abcdef01234567
secret=0123456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef
bucket=hangar-test

# 1. The binary (sqlite metadata: no LMDB, no system libraries beyond libc).
if [ ! -x "$bin" ]; then
    log "building garage $version into $tools (once; ~14 min on 2 cores)"
    mkdir -p "$tools"
    # Its own build folder: not the project's CARGO_TARGET_DIR, removed afterwards.
    CARGO_TARGET_DIR="$tools/garage-build" cargo install garage --version "$version" --locked \
        --root "$tools/garage-$version" --no-default-features --features bundled-libs,sqlite >&2 ||
        die "cargo install garage failed"
    rm -rf "$tools/garage-build"
fi

# 2. Config.
mkdir -p "$dir/meta" "$dir/data"
conf="$dir/garage.toml"
if [ ! -f "$conf" ]; then
    rpc_secret=$(od -An -tx1 -N32 /dev/urandom | tr -d ' \n')
    admin_token=$(od -An -tx1 -N32 /dev/urandom | tr -d ' \n')
    cat >"$conf" <<EOF
metadata_dir = "$dir/meta"
data_dir = "$dir/data"
db_engine = "sqlite"
replication_factor = 1
rpc_bind_addr = "127.0.0.1:$rpc_port"
rpc_public_addr = "127.0.0.1:$rpc_port"
rpc_secret = "$rpc_secret"

[s3_api]
s3_region = "garage"
api_bind_addr = "127.0.0.1:$s3_port"
root_domain = ".s3.garage.localhost"

[admin]
api_bind_addr = "127.0.0.1:$admin_port"
admin_token = "$admin_token"
EOF
    chmod 600 "$conf"
fi
g() { "$bin" -c "$conf" "$@"; }

# 3. The server.
if ! g status >/dev/null 2>&1; then
    log "starting garage server"
    setsid "$bin" -c "$conf" server >"$dir/garage.log" 2>&1 </dev/null &
    echo $! >"$dir/garage.pid"
    for _ in $(seq 1 100); do
        g status >/dev/null 2>&1 && break
        sleep 0.2
    done
    g status >/dev/null 2>&1 || die "garage did not answer within 20 s"
fi

# 4. Layout (one node holding everything), key and bucket.
if g status 2>/dev/null | grep -q "NO ROLE ASSIGNED"; then
    node=$(g node id -q 2>/dev/null | cut -d@ -f1)
    [ -n "$node" ] || die "cannot read the node id"
    g layout assign -z dc1 -c 1G "$node" >&2
    current=$(g layout show 2>/dev/null | sed -n 's/.*Current cluster layout version: \([0-9]*\).*/\1/p')
    g layout apply --version $((${current:-0} + 1)) >&2 || die "layout apply failed"
fi
if ! g key info "$key_id" >/dev/null 2>&1; then
    g key import --yes -n hangar-test "$key_id" "$secret" >&2 || die "key import failed"
fi
if ! g bucket info "$bucket" >/dev/null 2>&1; then
    g bucket create "$bucket" >&2 || die "bucket create failed"
fi
g bucket allow --read --write --owner "$bucket" --key "$key_id" >/dev/null 2>&1 || die "bucket allow failed"

echo "export HANGAR_TEST_S3=1"
echo "export HANGAR_TEST_S3_ENDPOINT=http://127.0.0.1:$s3_port"
echo "export HANGAR_TEST_S3_BUCKET=$bucket"
echo "export HANGAR_TEST_S3_KEY_ID=$key_id"
echo "export HANGAR_TEST_S3_SECRET=$secret"
echo "export HANGAR_TEST_S3_REGION=garage"
log "garage is up on 127.0.0.1:$s3_port (bucket $bucket)"
