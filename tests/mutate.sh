#!/bin/sh
# mutate.sh -- proves the tests can fail: each mutation below is a small,
# deliberate bug (a flipped sign, a dropped fsync, an ignored header). The
# script copies the tree (tracked and untracked-but-not-ignored files, plus
# the current build folder to save a full rebuild) into a scratch folder
# under /tmp -- the real tree is never touched -- builds it, checks that the
# tests it will use pass there unmutated, then for each mutation: applies
# it (an exact text replacement that must match once), rebuilds the test
# binaries named with it, runs them, and reports the mutation caught (some
# test failed) or SURVIVED (all passed), then restores the file.
#
# Not the whole of `make test` per mutation: each mutation names the test
# binaries that guard its code (several entries may repeat one mutation to
# prove that each of several tests catches it). That keeps a run to tens of
# minutes instead of hours.
#
#   sh tests/mutate.sh            every mutation; exit 1 if any survived
#   sh tests/mutate.sh M07 M18    just those
#   KEEP=1 sh tests/mutate.sh     keep the scratch folder
#
# Ends with "N caught, N survived". It runs under nice -n 19; not part of
# `make test`, but .ci/run runs it (`make mutate`) after the tests, so a
# mutation whose text the code no longer has (BROKEN) fails CI at once.
# A test of a mutation is a binary of build/*/tests or a script NAME.sh
# of tests/*/ (run with the built nbtf and nbtfd).
#
# Why no mutation sends the direction-rotation sign error to test_fit: the
# fit and the evaluation share that rotation, so a consistently wrong sign
# is only a different parameterisation the fit adapts to (test_dirs,
# test_planes and test_material catch it, M07-M09).
set -u
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BUILD=build/release
ONLY="$*"
SCRATCH=$(mktemp -d /tmp/nbtf-mutate.XXXXXX)
LOG="$SCRATCH/mutate.log"
trap '[ -n "${KEEP:-}" ] || rm -rf "$SCRATCH"' EXIT
NICE=${NICE:-nice -n 19}   # NICE="nice -n 10" where the timing tests need a little more

# ---- the mutations: ID | file | text | replacement | test binaries | what
# (fields split on '|'; the text must occur exactly once in the file)
MUTATIONS=$(cat <<'EOF'
M01|core/planes.c|    dw[OB3] += g;|    dw[OB3] -= g;|test_planes|offset-MLP output-bias gradient sign flipped
M02|core/planes.c|            din[i] += d1[o] * w[OW1 + o * OI + i];|            din[i] += 0.97f * d1[o] * w[OW1 + o * OI + i];|test_planes|offset-feature gradient 3% low
M03|core/planes.c|        a[k] += w00 * dout[k]; b[k] += w10 * dout[k];|        a[k] += w00 * dout[k]; b[k] += w01 * dout[k];|test_planes|bilinear scatter: a corner gets the wrong weight
M04|core/planes.c|        b->ddep[n] = 1.0f - th * th;|        b->ddep[n] = 1.0f;|test_planes|derivative of the tanh depth bound dropped
M05|core/planes.c|        u -= depth * b->sxy[2 * n];|        u += depth * b->sxy[2 * n];|test_planes|parallax shifts u the wrong way
M06|core/planes.c|            b->dpos[2 * n + 1] = gy * (float)nbtf_material_height(mt);|            b->dpos[2 * n + 1] = gy * (float)nbtf_material_width(mt);|test_planes|adapter share of dL/dv' scaled by the width
M07|core/dirs.c|    double y1 = -sp * a[0] + cp * a[1];|    double y1 = sp * a[0] + cp * a[1];|test_dirs|sign error in the direction rotation (test_dirs)
M08|core/dirs.c|    double y1 = -sp * a[0] + cp * a[1];|    double y1 = sp * a[0] + cp * a[1];|test_planes|sign error in the direction rotation (test_planes)
M09|core/dirs.c|    double y1 = -sp * a[0] + cp * a[1];|    double y1 = sp * a[0] + cp * a[1];|test_material|sign error in the direction rotation (test_material)
M11|core/dirs.c|    if (b[2] < 0.0) b[2] = -b[2];|    ;|test_planes|below-horizon wo no longer mirrored
M12|core/fit.c|    if ((size_t)v32[2] > n - 52) { rc = nb_err(NBTF_CORRUPT, "checkpoint material size"); goto done; }|    goto done;  /* validated: start over */|test_fit|resume validates the checkpoint, then restarts from epoch 0
M13|core/fit.c|    f->step = v64[2];|    f->step = 0;|test_fit|resume does not restore the step counter
M14|core/adam.c|    const float c2 = (float)(1.0 / (1.0 - pow(b2, (double)a->t)));|    const float c2 = 1.0f;|test_adam|Adam second-moment bias correction dropped
M15|proto/frames.c|    if (memcmp(hd, "NBS1", 4) != 0)|    if (0)|test_frames|NBS1 magic not checked
M16|proto/frames.c|        if (!is_finite_bits(x + i)) return i;|        if (0) return i;|test_frames|NaN/Inf in sample records not refused
M17|server/h_kserve.c|            if (!isfinite(q[i])) {|            if (0) {|test_kserve_input|KServe binary input: NaN/Inf check dropped
M18|server/store.c|(!lru \|\| m->last_use < lru->last_use)|(!lru \|\| m->last_use > lru->last_use)|test_store_evict|eviction takes the most recently used material
M19|server/store.c|            if (!m->refs && !m->pinned && !m->loading|            if (!m->refs && !m->loading|test_store_evict|scene-pinned materials evictable
M20|server/store.c|    if (rc == NBTF_OK && fsync(fd) != 0) rc = nb_err(nb_errno_rc(errno), "store: fsync %s: %s", tmp, strerror(errno));|    ;|test_store_faults|store temp file not fsynced
M21|server/store.c|    int durable = synced && sync_sub("materials") == NBTF_OK;|    int durable = synced;|test_store_faults|materials folder not fsynced after the rename
M22|server/upload.c|    if (fsync(u->fd) != 0) return nb_err(nb_errno_rc(errno), "fsync %s: %s", u->part, strerror(errno));|    ;|test_store_faults|job input not fsynced before its rename
M23|server/jobs.c|    if (fputs(text, f) < 0 \|\| fflush(f) != 0 \|\| fsync(fileno(f)) != 0)|    if (fputs(text, f) < 0 \|\| fflush(f) != 0)|test_store_faults|job.json not fsynced
M24|server/jobs.c|access(ck, F_OK) == 0 ? "resumed" : "restarted");|"resumed");|test_jobs|recovery claims a resume without a checkpoint
M25|server/jobs.c|    j->attempts++;|    ;|test_jobs|attempts not counted
M26|server/sched.c|Q.queries + t->n > cfg.queue_max_queries)|Q.queries + t->n > 2 * cfg.queue_max_queries)|test_server|eval queue admits twice its limit
M27|client/lib/http.c|            long ms = x->retry_after_s >= 0 ? x->retry_after_s * 1000 : 1000;|            long ms = c->opts.retry_wait_max_ms;|test_client_faults|client ignores Retry-After below the cap
M28|client/lib/http.c|            if (ms > c->opts.retry_wait_max_ms) ms = c->opts.retry_wait_max_ms;|            ;|test_client_faults|client does not cap Retry-After
M29|client/lib/http.c|(x->status == 503 \|\| x->status == 429) && attempt < tries)|(x->status == 503 \|\| x->status == 429) && attempt <= tries)|test_client_faults|client retries once more than asked
M30|client/lib/jobs.c|    return nc_err(j.error_code ? j.error_code : NBTFC_INTERNAL, "job %s failed: %s", id, j.error_detail);|    return nc_err(NBTFC_INTERNAL, "job %s failed: %s", id, j.error_detail);|test_client_jobs|a failed job's own error code replaced by INTERNAL
M31|client/lib/conn.c|"Authorization: Bearer %s"|"Authorization: Basic %s"|test_client|client sends the token in the wrong scheme
M32|server/variants.c|            else if (m) better = q > bqps \|\| (q == bqps && ps > bpsnr);|            else if (m) better = q < bqps \|\| (q == bqps && ps > bpsnr);|test_scene_targets|scene chooser takes the slowest variant that meets the target
M33|server/h_eval.c|    if (v) snprintf(label, cap, "%s", v);|    if (v && !sc) snprintf(label, cap, "%s", v);|test_scene_targets|the scene's variant wins over the request's explicit one
M34|core/matfile.c|        if (f32_core_psnr(vs[i]) > f32_core_psnr(vs[best])) best = i;|        if (f32_core_psnr(vs[i]) < f32_core_psnr(vs[best])) best = i;|test_figures test_scene_targets|the least accurate variant becomes the default
M35|core/figures.c|        nbtf_acc *dst = b < nb_in ? in : out;|        nbtf_acc *dst = b <= nb_in ? in : out;|test_figures|a view range takes one bin too many
M36|server/upload.c|    if (e == ENOSPC \|\| e == EDQUOT) return NBTF_NOSPACE;|    ;|test_store_faults|a full store answers 500 ioerr, not 507 nospace
M37|server/upload.c|    if (e == EROFS \|\| e == EACCES \|\| e == EPERM) return NBTF_READONLY;|    ;|test_store_faults|a read-only store answers 500 ioerr, not 503 readonly
M38|server/store.c|        json_object_set_new(*info, "durable", json_false());|        ;|test_store_faults|a replace that is live but not durable does not say so
M39|core/fit.c|    if (nbtf_material_width(m) != (int)f->W \|\| nbtf_material_height(m) != (int)f->H \|\||    if (0 \&\&|test_fuzz_ckpt|a compression checkpoint of another size is resumed (heap corruption)
M40|core/fit.c|        if (!isfinite(x) \|\| (i >= na \&\& x < 0)) {|        if (0) {|test_fuzz_ckpt|NaN or negative-v Adam moments of a compression checkpoint are resumed
M41|core/train.c|    if ((rc = all_finite(nbtf_decoder_params(t->dec), np, "decoder parameter")) != NBTF_OK \|\||    if (0 \|\||test_fuzz_ckpt|a NaN decoder parameter of a training checkpoint is resumed
M42|server/captar.c|    if (e == EISDIR \|\| e == ENOTDIR \|\| e == EEXIST \|\| e == ENAMETOOLONG \|\| e == ELOOP)|    if (0)|test_fuzz_captar|colliding tar entries fail as ioerr (a server error)
M43|server/jobs.c|            j->state = NB_JOB_QUEUED;|            j->state = NB_JOB_FAILED;|test_kill9|a job interrupted by a crash is given up
M44|server/store.c|    if ((rc = tmp_commit(tmp, "materials", name, ".nbtf")) != NBTF_OK) { rc = write_failed(rc); goto done; }|    (void)tmp_commit;|test_kill9|an upload is answered but never renamed into place
M46|core/fitopt.c|    o.tune = 1;             /* a decoder of the material's own (models/ACCURACY.md) */|    o.tune = 0;|test_fit_defaults.sh|fit jobs and nbtf compress default to the frozen fit
M47|server/jobs.c|        nbtf_fit_opts o = nbtf_fit_variant(\&j->spec.fit, j->spec.fit.tune);   /* as nbtf compress */|        nbtf_fit_opts o = j->spec.fit;|test_fit_defaults.sh|a job's tuned fit keeps a 20 x 20 H-plane where nbtf compress uses 64
M48|server/captar.c|        if (!name_ok(name)) {|        if (0) {|test_capture_archives.sh|capture archive entries may point outside the job folder
M49|server/captar.c|        if (archive_entry_hardlink(e) \|\| type == AE_IFLNK) {|        if (0) {|test_capture_archives.sh|links in a capture archive are extracted
M50|server/h_eval.c|    if ((rc = eval_args_check(r, extra)) != NBTF_OK) return rc;|    ;|test_cli_defects.sh|a misspelt eval option is evaluated silently with the default
M51|client/lib/eval.c|        if (!vals[i]) continue;|        if (1) continue;|test_scene_targets|libnbtfclient eval options are not sent
M52|core/planes.c|            for (int k = 0; k < NBTF_PLANE_F; k++) { ds[k] = gv * dh[k]; dg += sf[k] * dh[k]; }|            for (int k = 0; k < NBTF_PLANE_F; k++) { ds[k] = dh[k]; dg += sf[k] * dh[k]; }|test_planes|the fine H-plane's gradient ignores its gate
M53|client/cli/compare.c|    return v->ti == v->to \&\& (v->ti == 0 \|\| dp == 180.0f);|    return v->ti == v->to;|test_compare|nbtf compare counts wi = wo views as mirror views
M54|core/fit.c|        if (i >= f->nown) f->train[f->ntrain++] = (u32)i;|        if (0) f->train[f->ntrain++] = (u32)i;|test_fit|records lent by peak sharing can be held out (the figures leave the source's records)
M55|core/share.c|        if (!usable[i]) continue;|        ;|test_share|peak sharing lends held-out records
M61|core/confidence.c|        for (int j = 0; j < 3; j++) dz[3 * k + j] = A[3 * c->r + j];|        for (int j = 0; j < 3; j++) dz[3 * k + j] = A[3 * j + c->r];|test_confidence|the confidence's derivatives go through the transposed colour adapter
M62|core/confidence.c|        bad = !(c->v[i] >= 0 \&\& c->v[i] <= 1);|        bad = 0;|test_confidence|a confid section with values outside [0, 1] is read
M63|core/acquire.c|        if (a->ew) edge_grad(a, s->uraw, s->gu);|        ;|test_acquire|edge_smooth does not smooth while the U-plane is blurred
M45|core/fit.c|            if (!isfinite(pm[i])) { rc = nb_err(NBTF_NONFINITE, "the fit diverged: material parameter %zu is not finite", i); goto done; }|            ;|test_fuzz_ckpt|a diverged fit returns its non-finite material
M80|core/envmap.c|                double pa = (double)drawn[a * 4 + 3] + ra->pe, pb = (double)pm[a] + rb->pe;|                double pa = (double)drawn[a * 4 + 3], pb = (double)pm[a] + rb->pe;|test_envmap|env MIS: the material draws' weights ignore the map's density
M81|core/envmap.c|    double a = atan2(d[1], -d[0]) / (2 * M_PI) + 0.5;|    double a = atan2(-d[1], -d[0]) / (2 * M_PI) + 0.5;|test_envmap|the environment map is read mirrored
M82|server/stream.c|    size_t bad = first_zero_dir(q, (size_t)n);|    size_t bad = SIZE_MAX;|test_stream|a zero-length direction is found only after the streamed reply began
M83|core/err.c|    if (i < f->first) {|    if (1) {|test_gbuf test_exr|a parallel loop reports any failing item's error, not the first's (the bad G-buffer pixel, the damaged EXR chunk)
M84|server/h_sample.c|        nbtf_sample_weights(ss->drawn + b * 4, ss->rgb + b * 3, cnt,|        if (k) nbtf_sample_weights(ss->drawn + b * 4, ss->rgb + b * 3, cnt,|test_sample_http|the streamed :sample reply leaves the first chunk's weights out
M85|core/mem.c|    hint_huge(raw, size + HDR);|    (void)hint_huge;|test_exr|large blocks no longer ask for transparent huge pages (a G-buffer read maps 4 KiB pages)
FP1|core/mips.c|    *hi = *t > 0 ? *lo + 1 : *lo;|    *hi = *lo;|test_mips|filtered lookups never blend toward the coarser level
FP2|core/planes.c|        b->sxy[2 * n] = wx * iz / (float)nb_material_offset_width(mt);|        b->sxy[2 * n] = wx * iz / (float)W;|test_mips|a coarse level's parallax measured in its own (larger) texels
FP3|core/mips.c|        if (f < 0)|        if (f < -1)|test_mips|small negative footprints accepted
FP4|proto/frames.c|    size_t per = NBTF_NBQ_RECORD + ((fl \& NBTF_NBQ_FOOTPRINT) ? 1 : 0);|    size_t per = NBTF_NBQ_RECORD;|test_footprint_http|footprint frames read as 8-float records
FP5|client/lib/eval.c|                hdr[4] = 1;                     /* little-endian u32 flags = 1 */|                ;|test_footprint_http|libnbtfclient sends footprints under a flags-0 header
FP6|core/mipfit.c|dzp[j] = 2.0f * (zp[j] - c->t[3 * (n0 + k) + j]);|dzp[j] = -2.0f * (zp[j] - c->t[3 * (n0 + k) + j]);|test_mips|the mip fit climbs its loss
FP7|core/matfile.c|    if (rt[T_MIPS].seen && (rc = read_mips(b, &rt[T_MIPS], m)) != NBTF_OK) goto done;|    ;|test_mips|a file's fitted levels are not read (averages served)
FP8|core/mips.c|            int r2 = nbtf_material_eval_prec(m, dec, q, N, rgb, prec);|            int r2 = NBTF_OK;|test_mips|a bad query among level-sorted ones is named by its sorted position
FP9|core/mips.c|            for (int c = 0; c < F; c++) o[c] = (float)(acc[c] / (double)Wi);|            for (int c = 0; c < F; c++) o[c] = (float)(acc[c] / (double)Wi * 1.00001);|test_mips|the pyramid's area weights sum to a little more than 1
EOF
)

say() { echo "$*" | tee -a "$LOG"; }

# ---- the scratch tree
say "scratch tree: $SCRATCH/tree"
mkdir -p "$SCRATCH/tree"
(cd "$ROOT" && git ls-files -co --exclude-standard -z | xargs -0 tar -cf - 2>/dev/null) | tar -xf - -C "$SCRATCH/tree"
[ -d "$ROOT/$BUILD" ] && mkdir -p "$SCRATCH/tree/build" && cp -a "$ROOT/$BUILD" "$SCRATCH/tree/build/"
cd "$SCRATCH/tree" || exit 2
if ! $NICE make -j2 all >"$SCRATCH/build.log" 2>&1; then
    say "the unmutated scratch tree does not build (see $SCRATCH/build.log)"; KEEP=1; exit 2
fi

# selected mutations
sel() {
    echo "$MUTATIONS" | while IFS= read -r line; do
        id=${line%%|*}
        if [ -z "$ONLY" ] || echo " $ONLY " | grep -q " $id "; then echo "$line"; fi
    done
}

run_tests() {   # test binaries or scripts (NAME.sh under tests/*/)...; prints the first that fails, returns 1 then
    for t in "$@"; do
        case "$t" in
        *.sh) cmd="sh $(ls tests/*/"$t" | head -n 1)" ;;
        *)    cmd="$BUILD/tests/$t" ;;
        esac
        if ! NBTF_BIN="$BUILD/bin/nbtf" NBTFD_BIN="$BUILD/bin/nbtfd" timeout 900 $NICE $cmd \
                >"$SCRATCH/last-$t.log" 2>&1 </dev/null; then
            echo "$t"; return 1
        fi
    done
    return 0
}

# ---- the baseline: every test used must pass on the unmutated tree
sel > "$SCRATCH/list"
# (read without -r: a '\|' inside a field is a literal '|', not a separator)
tests=$(while IFS='|' read id file old new ts what; do for t in $ts; do echo "$t"; done; done \
        < "$SCRATCH/list" | sort -u)
$NICE make -j2 $(for t in $tests; do case "$t" in *.sh) ;; *) printf '%s/tests/%s ' "$BUILD" "$t";; esac; done) \
    >>"$SCRATCH/build.log" 2>&1
if bad=$(run_tests $tests); then say "baseline: $(echo $tests | wc -w) test binaries pass unmutated"
else say "baseline: $bad fails on the unmutated tree (log: $SCRATCH/last-$bad.log)"; KEEP=1; exit 2; fi

# ---- the mutations
caught=0; survived=0; broken=0
while IFS='|' read id file old new ts what; do
    cp -p "$file" "$SCRATCH/orig"
    if ! OLD="$old" NEW="$new" python3 - "$file" <<'PY'
import os, sys
p = sys.argv[1]
old = os.environ["OLD"]
new = os.environ["NEW"]
s = open(p).read()
if s.count(old) != 1:
    sys.exit("%d matches" % s.count(old))
open(p, "w").write(s.replace(old, new))
PY
    then
        say "BROKEN   $id $file: the text to mutate is not there exactly once (update the list)"
        broken=$((broken + 1)); continue
    fi
    # the binaries the tests run: the named test binaries, or all of them for
    # a script or for a mutation of the CLI (test binaries run bin/nbtf too)
    targets=$(for t in $ts; do case "$t" in *.sh) echo all;; *) printf '%s/tests/%s ' "$BUILD" "$t";; esac; done | sort -u)
    case "$file" in client/cli/*) targets=all;; esac
    if ! $NICE make -j2 $targets >"$SCRATCH/build-$id.log" 2>&1 </dev/null; then
        say "BROKEN   $id: the mutated tree does not build (log: $SCRATCH/build-$id.log)"
        broken=$((broken + 1))
    elif by=$(run_tests $ts); then
        say "SURVIVED $id $file: $what (ran: $ts)"
        survived=$((survived + 1))
    else
        say "caught   $id $file: $what (by $by)"
        caught=$((caught + 1))
    fi
    cp -p "$SCRATCH/orig" "$file" && touch "$file"     # newer than the mutated objects
done < "$SCRATCH/list"
[ "$broken" -eq 0 ] || say "$broken mutations could not be applied or built"
say "$caught caught, $survived survived"
[ "$survived" -eq 0 ] && [ "$broken" -eq 0 ]
