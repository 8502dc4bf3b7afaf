#!/bin/sh
# test_deploy_config.sh -- the deploy/ files, checked as far as this
# machine allows (no container runtime, no cluster, no nginx needed):
#   - the container's config (deploy/container-conf.sh) listens on
#     0.0.0.0:8080 with the store in /var/lib/nbtf, and with the image's
#     environment (the ENV lines of deploy/Dockerfile) nbtfd starts there
#     with NBTFD_AUTH_INSECURE=1 alone, or with NBTFD_AUTH_TOKEN_FILE;
#   - the Kubernetes ConfigMaps of deploy/k8s.yaml and deploy/k8s-cluster.yaml
#     (YAML-parsed) are what the daemon runs with under the image's
#     environment: no NBTFD_* variable of the image overrides one of their
#     keys; the cluster's shared store and jobs are on its RWX volume;
#   - the image copies no training checkpoints and .dockerignore keeps
#     .git, build outputs and checkpoints out of the build context;
#   - deploy/nginx-replicas.conf sends every /v1/jobs path to one fixed
#     key and its body limits equal the daemon's http.body_max and
#     jobs.input_max;
#   - systemd-analyze verify finds nothing to say about deploy/nbtfd.service,
#     which runs as its own user with the store as its one writable path.
set -u
BIN=${NBTFD_BIN:-build/release/bin/nbtfd}
BIN=$(cd "$(dirname "$BIN")" && pwd)/$(basename "$BIN")
T=$(mktemp -d /tmp/nbtfd-deploy-XXXXXX)
pid=""
cleanup() { [ -n "$pid" ] && kill "$pid" 2>/dev/null; rm -rf "$T"; }
trap cleanup EXIT
fail() { echo "FAIL: $*"; exit 1; }
have() { command -v "$1" >/dev/null 2>&1; }

# the image's environment: ENV KEY=VALUE [KEY=VALUE...] with continuations
image_env() {
    sed -n '/^ENV /,/[^\\]$/p' deploy/Dockerfile | sed -e 's/^ENV //' -e 's/\\$//' | tr -s ' \t' '\n\n' | grep '='
}
image_env > "$T/env"
dump() { (set -a; . "$T/env"; set +a; env "$@" "$BIN" --config "$T/conf" --dump-config) 2>&1; }
value() { awk -v k="$1" '$1 == k { print $2 }'; }

# ---- the container ----
sh deploy/container-conf.sh < deploy/nbtfd.conf > "$T/conf" || fail "container-conf.sh"
d=$(dump) || fail "container config: $d"
[ "$(echo "$d" | value listen)" = 0.0.0.0:8080 ] || fail "container listen: $(echo "$d" | value listen)"
[ "$(echo "$d" | value store)" = /var/lib/nbtf ] || fail "container store: $(echo "$d" | value store)"
# started as `docker run -e NBTFD_AUTH_INSECURE=1` (the port: any free one)
start_container() {
    (set -a; . "$T/env"; set +a; env "$@" "$BIN" --config "$T/conf" --listen 0.0.0.0:0 --store "$T/store" \
        --ready-file "$T/port") >"$T/log" 2>&1 &
    pid=$!
    for i in $(seq 1 500); do
        [ -s "$T/port" ] && return 0
        kill -0 "$pid" 2>/dev/null || { pid=""; return 1; }
        sleep 0.02
    done
    return 1
}
stop_container() { kill "$pid"; wait "$pid"; st=$?; pid=""; rm -f "$T/port"; [ "$st" = 0 ] || fail "exit status $st"; }
start_container NBTFD_AUTH_INSECURE=1 || fail "container with NBTFD_AUTH_INSECURE=1 does not start: $(tail -n 3 "$T/log")"
code=$(curl -s -o /dev/null -w '%{http_code}' "http://127.0.0.1:$(cat "$T/port")/readyz")
[ "$code" = 200 ] || fail "container readyz $code"
stop_container
echo "token-for-the-deploy-test-0123456789" > "$T/token"
start_container NBTFD_AUTH_TOKEN_FILE="$T/token" || fail "container with a token does not start: $(tail -n 3 "$T/log")"
stop_container
if start_container; then fail "the container starts on 0.0.0.0 without a token"; fi

# ---- the ConfigMap under the image's environment ----
if have python3 && python3 -c 'import yaml' 2>/dev/null; then
    python3 - "$T/conf" <<'EOF' || fail "deploy/k8s.yaml"
import sys, yaml
docs = list(yaml.safe_load_all(open("deploy/k8s.yaml")))
kinds = [d["kind"] for d in docs]
cm = next(d for d in docs if d["kind"] == "ConfigMap")
open(sys.argv[1], "w").write(cm["data"]["nbtfd.conf"])
sts = next((d for d in docs if d["kind"] == "StatefulSet"), None)
assert sts, "no StatefulSet: %s" % kinds
# one daemon per store: every replica has its own claim, none shares one
spec = sts["spec"]["template"]["spec"]
assert not any("persistentVolumeClaim" in v for v in spec.get("volumes", [])), "a shared store claim"
assert any(t["metadata"]["name"] == "store" for t in sts["spec"]["volumeClaimTemplates"])
EOF
    d=$(dump) || fail "ConfigMap config: $d"
    grep -v '^[[:space:]]*\(#\|$\)' "$T/conf" | while read -r k v; do
        got=$(echo "$d" | value "$k")
        [ "$got" = "$v" ] || { echo "FAIL: ConfigMap $k = $v, but the image runs with $got"; exit 1; }
    done || exit 1
    # the cluster: one RWX volume holds the shared store and the jobs of
    # every replica, each replica keeps its own store claim, and the
    # router's nginx.conf routes and fails over as deploy/nginx-cluster.conf
    python3 - "$T/cconf" <<'EOF' || fail "deploy/k8s-cluster.yaml"
import sys, yaml
docs = list(yaml.safe_load_all(open("deploy/k8s-cluster.yaml")))
by = {(d["kind"], d["metadata"]["name"]): d for d in docs}
conf = by[("ConfigMap", "nbtfd-cluster-config")]["data"]["nbtfd.conf"]
open(sys.argv[1], "w").write(conf)
kv = dict(l.split(None, 1) for l in conf.splitlines() if l.strip() and not l.startswith("#"))
pvc = by[("PersistentVolumeClaim", "nbtf-shared")]
assert pvc["spec"]["accessModes"] == ["ReadWriteMany"], "the shared claim is not RWX"
sts = by[("StatefulSet", "nbtfd")]
spec = sts["spec"]["template"]["spec"]
vol = next(v["name"] for v in spec["volumes"] if v.get("persistentVolumeClaim", {}).get("claimName") == "nbtf-shared")
mnt = next(m["mountPath"] for m in spec["containers"][0]["volumeMounts"] if m["name"] == vol)
for k in ("store.shared", "jobs.dir"):
    assert kv[k].strip().startswith(mnt + "/"), "%s %s is not on the shared volume %s" % (k, kv[k], mnt)
assert not kv["store"].strip().startswith(mnt), "a replica's own store on the shared volume"
assert any(t["metadata"]["name"] == "store" for t in sts["spec"]["volumeClaimTemplates"])
assert sts["spec"]["replicas"] >= 2 and kv["jobs.queue"].strip() == "redis"
ngx = by[("ConfigMap", "nbtfd-router")]["data"]["nginx.conf"]
for line in ("hash $nbtf_route consistent;", "proxy_next_upstream error timeout http_502 http_503 http_504 non_idempotent;",
             "~^/v1/materials/(?<m>[A-Za-z0-9._-]+)   $m;"):
    assert line in ngx, "router nginx.conf lacks: " + line
    assert line in open("deploy/nginx-cluster.conf").read(), "deploy/nginx-cluster.conf lacks: " + line
assert ngx.count(" resolve ") == sts["spec"]["replicas"], "one upstream server per replica"
EOF
    cp "$T/cconf" "$T/conf"
    d=$(dump) || fail "k8s-cluster ConfigMap config: $d"
    grep -v '^[[:space:]]*\(#\|$\)' "$T/cconf" | while read -r k v; do
        got=$(echo "$d" | value "$k")
        [ "$got" = "$v" ] || { echo "FAIL: k8s-cluster ConfigMap $k = $v, but the image runs with $got"; exit 1; }
    done || exit 1
else
    echo "skip: no python3 yaml, deploy/k8s.yaml not parsed"
fi

# ---- the image's contents ----
[ -f .dockerignore ] || fail "no .dockerignore"
for p in .git build models/checkpoints; do
    grep -qx "$p" .dockerignore || fail ".dockerignore lacks $p"
done
grep -n 'COPY.*models/' deploy/Dockerfile | grep -v 'models/\*\.nbd' && fail "the image copies more of models/ than the decoders"

# ---- nginx ----
N=deploy/nginx-replicas.conf
grep -F '~^/v1/jobs(/|:|$)' $N | grep -q '"nbtf-jobs";' || fail "$N: /v1/jobs paths not mapped to one key"
grep -q 'hash \$nbtf_route consistent;' $N || fail "$N: the upstream does not hash on the routing key"
size_of() { awk -v k="$1" '$1 == k { print $2 }' deploy/nbtfd.conf; }
body=$(size_of http.body_max); jobs=$(size_of jobs.input_max)
[ "$body" = $((256 * 1024 * 1024)) ] || fail "http.body_max $body is not nginx's 256m"
[ "$jobs" = $((64 * 1024 * 1024 * 1024)) ] || fail "jobs.input_max $jobs is not nginx's 64g"
grep -q '^    client_max_body_size 256m;' $N || fail "$N: client_max_body_size is not 256m"
sed -n '/location \/v1\/jobs {/,/}/p' $N | grep -q 'client_max_body_size 64g;' || fail "$N: jobs are not allowed 64g"
sed -n '/location \/v1\/jobs {/,/}/p' $N | grep -q 'proxy_next_upstream off;' || fail "$N: a job POST may be retried elsewhere"

# ---- systemd ----
U=deploy/nbtfd.service
for k in 'DynamicUser=yes' 'User=nbtf' 'NoNewPrivileges=yes' 'ProtectSystem=strict' 'ReadWritePaths=/var/lib/nbtf' 'StateDirectory=nbtf'; do
    grep -qx "$k" $U || fail "$U lacks $k"
done
[ "$(grep -c '^ReadWritePaths=' $U)" = 1 ] || fail "$U: more than one writable path"
if have systemd-analyze; then
    sed "s|/usr/local/bin/nbtfd|$BIN|" $U > "$T/nbtfd.service"
    out=$(systemd-analyze verify "$T/nbtfd.service" 2>&1)
    [ -z "$out" ] || fail "systemd-analyze verify: $out"
else
    echo "skip: no systemd-analyze"
fi
echo "deploy config ok"
