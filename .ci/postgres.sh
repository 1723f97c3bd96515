#!/usr/bin/env bash
# A throwaway PostgreSQL server for the test suite.
#
#   .ci/postgres.sh start [ENV_FILE]   install PostgreSQL if missing (apt-get), create a cluster
#                                      in a temporary folder, start it on 127.0.0.1 at a free
#                                      port, create the database facebooth_test, and write
#                                      ENV_FILE (default: $TMPDIR/facebooth-postgres.env) with
#                                        export FACEBOOTH_TEST_POSTGRES_URL=postgresql+psycopg://...
#                                        export FACEBOOTH_PG_DIR=/tmp/facebooth-pg.XXXX
#                                      The same lines go to stdout, so both work:
#                                        .ci/postgres.sh start env.sh && . env.sh
#                                        eval "$(.ci/postgres.sh start)"
#   .ci/postgres.sh stop [ENV_FILE]    stop that server and remove its folder and ENV_FILE.
#
# PostgreSQL refuses to run as root: as root the cluster belongs to the `postgres` user
# (created by the Debian package) and its commands run through runuser.
set -euo pipefail

verb=${1:-}
env_file=${2:-${TMPDIR:-/tmp}/facebooth-postgres.env}
log() { echo "postgres.sh: $*" >&2; }

find_bindir() {
    local cmd
    if cmd=$(command -v pg_ctl) && [ -x "$(dirname "$(readlink -f "$cmd")")/createdb" ] \
        && [ -x "$(dirname "$(readlink -f "$cmd")")/initdb" ]; then
        dirname "$(readlink -f "$cmd")"
        return 0
    fi
    local dir
    dir=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1 || true)
    if [ -n "$dir" ] && [ -x "$dir/pg_ctl" ] && [ -x "$dir/initdb" ] && [ -x "$dir/createdb" ]; then
        echo "$dir"
        return 0
    fi
    return 1
}

as_owner() {
    if [ "$(id -u)" = 0 ]; then
        runuser -u postgres -- "$@"
    else
        "$@"
    fi
}

free_port() {
    python3 - <<'PY'
import socket
s = socket.socket()
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1])
s.close()
PY
}

start() {
    local bindir
    # An env file of a server that is still there (an empty file, e.g. from mktemp, is fine).
    local previous
    previous=$(sed -n 's/^export FACEBOOTH_PG_DIR=//p' "$env_file" 2>/dev/null || true)
    if [ -n "$previous" ] && [ -d "$previous" ]; then
        log "$env_file names a server in $previous; run '$0 stop $env_file' first"
        exit 1
    fi
    if ! bindir=$(find_bindir); then
        if [ "$(id -u)" != 0 ]; then
            log "PostgreSQL is not installed and installing it needs root"
            exit 1
        fi
        log "installing PostgreSQL with apt-get"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update >&2
        apt-get install -y --no-install-recommends postgresql >&2
        bindir=$(find_bindir) || { log "PostgreSQL installed but initdb/pg_ctl not found"; exit 1; }
    fi
    if [ "$(id -u)" = 0 ] && ! id postgres >/dev/null 2>&1; then
        log "running as root but there is no 'postgres' user to own the cluster"
        exit 1
    fi
    local dir port url
    dir=$(mktemp -d "${TMPDIR:-/tmp}/facebooth-pg.XXXXXX")
    mkdir -p "$dir/data" "$dir/socket"
    if [ "$(id -u)" = 0 ]; then
        chown -R postgres: "$dir"
    fi
    as_owner "$bindir/initdb" -D "$dir/data" -U postgres -A trust -E UTF8 --no-sync >"$dir/initdb.log" 2>&1 \
        || { cat "$dir/initdb.log" >&2; rm -rf "$dir"; exit 1; }
    local tries=0
    while :; do
        port=$(free_port)
        if as_owner "$bindir/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 \
            -o "-c listen_addresses=127.0.0.1 -p $port -k $dir/socket -c fsync=off -c synchronous_commit=off -c full_page_writes=off" \
            start >&2; then
            break
        fi
        tries=$((tries + 1))
        if [ "$tries" -ge 3 ]; then
            cat "$dir/server.log" >&2 || true
            rm -rf "$dir"
            log "the server did not start"
            exit 1
        fi
    done
    as_owner "$bindir/createdb" -h 127.0.0.1 -p "$port" -U postgres facebooth_test
    url="postgresql+psycopg://postgres@127.0.0.1:$port/facebooth_test"
    {
        echo "export FACEBOOTH_TEST_POSTGRES_URL=$url"
        echo "export FACEBOOTH_PG_DIR=$dir"
        echo "export FACEBOOTH_PG_BINDIR=$bindir"
    } >"$env_file"
    log "$("$bindir/pg_ctl" --version) on 127.0.0.1:$port (folder $dir, env file $env_file)"
    cat "$env_file"
}

stop() {
    if [ ! -f "$env_file" ]; then
        log "no env file $env_file: nothing to stop"
        exit 0
    fi
    # shellcheck disable=SC1090
    . "$env_file"
    if [ -n "${FACEBOOTH_PG_DIR:-}" ] && [ -d "$FACEBOOTH_PG_DIR/data" ]; then
        as_owner "$FACEBOOTH_PG_BINDIR/pg_ctl" -D "$FACEBOOTH_PG_DIR/data" -m fast -w stop >&2 || true
    fi
    case "${FACEBOOTH_PG_DIR:-}" in
        */facebooth-pg.*) rm -rf "$FACEBOOTH_PG_DIR" ;;
        *) log "refusing to remove unexpected folder '${FACEBOOTH_PG_DIR:-}'" ;;
    esac
    rm -f "$env_file"
    log "stopped"
}

case "$verb" in
    start) start ;;
    stop) stop ;;
    *)
        echo "usage: $0 start|stop [ENV_FILE]" >&2
        exit 2
        ;;
esac
