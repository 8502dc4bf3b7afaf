/* store.c -- the store directory (PROTOCOL.md §11) and the objects resident
 * in memory: materials and decoders, refcounted, loaded lazily and evicted
 * least-recently-used under store.mem_budget.
 *
 * Handles: nb_store_mat_get gives a counted handle; eviction, replacement
 * and deletion never free a material with refs > 0 -- a replaced or deleted
 * one is marked stale (invisible to lookups) and freed by its last put. A
 * material being loaded is a placeholder (loading = 1) so that the file is
 * read and parsed without the lock, and a second request for the same
 * name waits for the first load instead of loading it twice.
 *
 * Decoders: every resident material points at a decoder entry named
 * TIER-HASH, shared by all materials that name that decoder -- which is
 * what lets the scheduler batch their queries together. A material that
 * embeds its decoder gets an entry cloned from the embedded copy, shared
 * with any other material embedding the same weights. Shipped decoders
 * (models/TIER.nbd) are loaded at start and stay.
 *
 * A cluster's shared store (store.shared, PROTOCOL.md §11): the materials
 * and decoders of every replica live in one folder they all mount; each
 * replica keeps its own STORE (its lock, scenes, tmp) and its own resident
 * copies and LRU. What makes sharing safe:
 *   - every file appears by rename from SHARED/tmp after fsync, so a reader
 *     on any replica sees one whole version, never a mix of two writers;
 *   - a resident copy is used only while the file is the one it was loaded
 *     from (inode, mtime, size: a new version is a new file, so this is its
 *     version number), checked by one stat on each use: a replica holding
 *     an old version notices the new one at its next request;
 *   - writers of one material take flock(SHARED/locks/NAME.lock), one lock
 *     per material, never one per store, so replicas write side by side;
 *   - a shared store that cannot be reached keeps what is resident served
 *     and refuses writes with 503 readonly (nothing was written). */
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <stdlib.h>
#include <string.h>
#include <sys/file.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>
#include "nbtfd.h"

enum { SRC_EMBEDDED, SRC_STORE, SRC_SHIPPED };
static const char *src_name[] = { "embedded", "store", "shipped" };

struct nb_dec {
    char name[48];              /* TIER-HASH */
    nbtf_decoder *d;
    uint64_t hash;
    int source, refs;
    size_t bytes;
    nb_dec *next;
};

typedef struct scene {
    char name[NB_NAME_MAX + 1];
    json_t *spec;               /* {"name", "materials": [...], "tiers": [...], targets} */
    json_t *choice;             /* material name -> {"variant", "precision", ...} (variants.c) */
    int targeted;               /* the spec states target_db or min_qps */
    struct scene *next;
} scene;

static struct {
    char dir[1024];
    char shared[1024];          /* store.shared ("": none): materials and decoders */
    pthread_mutex_t mu;
    pthread_cond_t cv;
    nb_mat *mats;
    nb_dec *decs;
    scene *scenes;
    size_t bytes;
    uint64_t tick, evictions;
} S = { .mu = PTHREAD_MUTEX_INITIALIZER, .cv = PTHREAD_COND_INITIALIZER };

const char *nb_store_dir(void) { return S.dir; }
const char *nb_store_shared_dir(void) { return S.shared; }

static void dec_name(enum nbtf_tier t, uint64_t h, char *out, size_t cap) {
    snprintf(out, cap, "%s-%016llx", nbtf_tier_name(t), (unsigned long long)h);
}

/* ---- files ---- */

/* The folder that holds sub: materials, decoders (and the tmp and locks
 * of their writes) are the cluster's when a shared store is set; scenes,
 * the store lock and a local queue's jobs are always this daemon's. */
static const char *root_of(const char *sub) {
    if (S.shared[0] && (!strcmp(sub, "materials") || !strcmp(sub, "decoders") || !strcmp(sub, "locks")))
        return S.shared;
    return S.dir;
}

static int path_of(char *out, size_t cap, const char *sub, const char *name, const char *ext) {
    int n = snprintf(out, cap, "%s/%s/%s%s", root_of(sub), sub, name, ext);
    return n > 0 && (size_t)n < cap ? NBTF_OK : nb_err(NBTF_RANGE, "path too long");
}

int nb_store_mat_path(const char *name, char *path, size_t cap) {
    return path_of(path, cap, "materials", name, ".nbtf");
}

static int fsync_dir(const char *dir) {
    int fd = open(dir, O_RDONLY | O_DIRECTORY);
    if (fd < 0) return NBTF_IOERR;
    int ok = fsync(fd) == 0, e = errno;
    close(fd);
    errno = e;                  /* the caller names fsync's failure */
    return ok ? NBTF_OK : NBTF_IOERR;
}

/* STORE/tmp/NAME.ext.XXXXXX, written and fsynced; tmp gets its path. The
 * slow half of an atomic write, done without the store lock. */
static int tmp_write(const char *sub, const char *name, const char *ext, const void *buf, size_t len,
                     char *tmp, size_t cap) {
    int fd, rc = NBTF_OK;
    /* in the folder of sub: a rename never crosses file systems */
    snprintf(tmp, cap, "%s/tmp/%s%s.XXXXXX", root_of(sub), name, ext);
    if ((fd = mkstemp(tmp)) < 0) return nb_err(nb_errno_rc(errno), "store: cannot create %s: %s", tmp, strerror(errno));
    const char *p = buf;
    size_t left = len;
    while (left) {
        ssize_t w = write(fd, p, left);
        if (w < 0 && errno == EINTR) continue;
        if (w <= 0) { rc = nb_err(nb_errno_rc(errno), "store: write %s: %s", tmp, strerror(errno)); break; }
        p += w;
        left -= (size_t)w;
    }
    if (rc == NBTF_OK && fsync(fd) != 0) rc = nb_err(nb_errno_rc(errno), "store: fsync %s: %s", tmp, strerror(errno));
    if (close(fd) != 0 && rc == NBTF_OK) rc = nb_err(nb_errno_rc(errno), "store: close %s", tmp);
    if (rc != NBTF_OK) unlink(tmp);
    return rc;
}

/* The fast half: rename into sub/NAME.ext (the moment the new file
 * becomes visible, so callers do it under the lock together with what
 * must change at the same moment). The directory fsync comes after. */
static int tmp_commit(const char *tmp, const char *sub, const char *name, const char *ext) {
    char dst[1200];
    int rc;
    if ((rc = path_of(dst, sizeof dst, sub, name, ext)) != NBTF_OK) { unlink(tmp); return rc; }
    if (rename(tmp, dst) != 0) {
        rc = nb_err(nb_errno_rc(errno), "store: rename to %s: %s", dst, strerror(errno));
        unlink(tmp);
        return rc;
    }
    return NBTF_OK;
}

static int sync_sub(const char *sub) {
    char dir[1100];
    snprintf(dir, sizeof dir, "%s/%s", root_of(sub), sub);
    return fsync_dir(dir) == NBTF_OK ? NBTF_OK : nb_err(nb_errno_rc(errno), "store: fsync %s: %s", dir, strerror(errno));
}

/* temp file, fsync, rename, fsync of the directory: a crash leaves either
 * the old file or the new one, never half of one. */
static int write_atomic(const char *sub, const char *name, const char *ext, const void *buf, size_t len) {
    char tmp[1200];
    int rc;
    if ((rc = tmp_write(sub, name, ext, buf, len, tmp, sizeof tmp)) != NBTF_OK) return rc;
    if ((rc = tmp_commit(tmp, sub, name, ext)) != NBTF_OK) return rc;
    return sync_sub(sub);
}

/* A read-only mapping of a store file: only the pages a parser touches are
 * read, so header facts of a large material cost a page or two. */
typedef struct { void *p; size_t len; } mapping;

static int map_file(const char *path, mapping *m) {
    struct stat st;
    int fd = open(path, O_RDONLY);
    m->p = NULL;
    m->len = 0;
    if (fd < 0) return errno == ENOENT ? NBTF_NOTFOUND : nb_err(NBTF_IOERR, "open %s: %s", path, strerror(errno));
    if (fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) { close(fd); return nb_err(NBTF_IOERR, "%s is not a file", path); }
    m->len = (size_t)st.st_size;
    if (m->len) {
        m->p = mmap(NULL, m->len, PROT_READ, MAP_PRIVATE, fd, 0);
        if (m->p == MAP_FAILED) { m->p = NULL; close(fd); return nb_err(NBTF_IOERR, "mmap %s", path); }
    }
    close(fd);
    return NBTF_OK;
}

static void unmap_file(mapping *m) {
    if (m->p) munmap(m->p, m->len);
    m->p = NULL;
}

/* Identity of a store file: a resident copy is used only while the file
 * is the one it was loaded from, so a store shared by several replicas
 * (or edited by hand) never serves a replaced or deleted material. */
static int path_identity(const char *path, uint64_t id[3]) {
    struct stat st;
    if (stat(path, &st) != 0) return 0;
    id[0] = (uint64_t)st.st_ino;
    id[1] = (uint64_t)st.st_mtim.tv_sec * 1000000000ull + (uint64_t)st.st_mtim.tv_nsec;
    id[2] = (uint64_t)st.st_size;
    return 1;
}

static int file_identity(const char *name, uint64_t id[3]) {
    char path[1200];
    return nb_store_mat_path(name, path, sizeof path) == NBTF_OK && path_identity(path, id);
}

/* ---- the shared store: reachability and the writer lock of a material ---- */

/* A shared store is reachable while its materials folder can be looked
 * at: an unmounted volume, a lost NFS server (mounted soft: EIO) or a
 * folder taken away all fail here, while a material deleted by another
 * replica does not. */
static int shared_reachable(void) {
    char p[1100];
    struct stat st;
    if (!S.shared[0]) return 1;
    snprintf(p, sizeof p, "%s/materials", S.shared);
    return stat(p, &st) == 0 && S_ISDIR(st.st_mode);
}

/* A write to the store that failed with rc: when the shared store is
 * unreachable, say so as readonly (503: retry elsewhere or later), since
 * nothing was written and what is resident is still served. */
static int write_failed(int rc) {
    char why[512];
    if (rc == NBTF_OK || shared_reachable()) return rc;
    snprintf(why, sizeof why, "%s", nbtf_errdetail());     /* nb_err writes where detail is read */
    return nb_err(NBTF_READONLY, "shared store %s is unreachable (%s): nothing was written; this replica "
                  "still serves the materials it holds in memory", S.shared, why);
}

/* rc with "store.shared: " before the detail the failing call left */
static int shared_err(int rc) {
    char why[512];
    snprintf(why, sizeof why, "%s", nbtf_errdetail());
    return nb_err(rc, "store.shared %s: %s", S.shared, why);
}

/* The writer lock of one material in a shared store: *fd holds
 * flock(SHARED/locks/NAME.lock) until mat_unlock. Uploads, replaces,
 * deletes and job results of one name on every replica take it in turn;
 * other names are not held up. Lock files stay (removing one would let two
 * writers lock two different files of one name). Alone, *fd = -1: the
 * store lock already makes this daemon the only writer. Within one replica
 * S.mu orders writers anyway, so NFS, which emulates flock with locks owned
 * by the process, still excludes what matters: the other replicas. */
static int mat_lock(const char *name, int *fd) {
    char p[1200];
    *fd = -1;
    if (!S.shared[0]) return NBTF_OK;
    if (path_of(p, sizeof p, "locks", name, ".lock") != NBTF_OK) return NBTF_RANGE;
    /* held through a read-only descriptor, created once if need be */
    int f = open(p, O_RDONLY | O_CLOEXEC);
    if (f < 0 && errno == ENOENT) {
        int w = open(p, O_WRONLY | O_CREAT | O_CLOEXEC, 0644);
        if (w < 0) return nb_err(nb_errno_rc(errno), "store: cannot create %s: %s", p, strerror(errno));
        close(w);
        f = open(p, O_RDONLY | O_CLOEXEC);
    }
    if (f < 0) return nb_err(nb_errno_rc(errno), "store: cannot open %s: %s", p, strerror(errno));
    while (flock(f, LOCK_EX) != 0) {
        if (errno == EINTR) continue;
        int e = errno;
        close(f);
        return nb_err(NBTF_IOERR, "store: cannot lock %s: %s", p, strerror(e));
    }
    *fd = f;
    return NBTF_OK;
}

static void mat_unlock(int fd) {
    if (fd >= 0) close(fd);     /* drops the flock */
}

/* One log line a minute while resident copies are served without their
 * shared store (lock held). */
static void unreachable_note(void) {
    static double last = -1e9;
    if (nb_now() - last < 60) return;
    last = nb_now();
    nb_log("shared store %s is unreachable: serving the materials resident here", S.shared);
}

/* ---- decoders (lock held) ---- */

static nb_dec *dec_find(const char *name) {
    for (nb_dec *d = S.decs; d; d = d->next)
        if (!strcmp(d->name, name)) return d;
    return NULL;
}

static nb_dec *dec_add(nbtf_decoder *d, int source) {
    nb_dec *e = calloc(1, sizeof *e);
    if (!e) return NULL;
    e->d = d;
    e->hash = nbtf_decfile_hash(d);
    e->source = source;
    e->bytes = nbtf_decoder_nparams(d) * sizeof(float) * 2;    /* params + packed copy */
    dec_name(nbtf_decoder_tier(d), e->hash, e->name, sizeof e->name);
    e->next = S.decs;
    S.decs = e;
    S.bytes += e->bytes;
    return e;
}

static void dec_unref(nb_dec *e) {
    if (!e || --e->refs > 0 || e->source == SRC_SHIPPED) return;
    for (nb_dec **pp = &S.decs; *pp; pp = &(*pp)->next)
        if (*pp == e) { *pp = e->next; break; }
    S.bytes -= e->bytes;
    nbtf_decoder_free(e->d);
    free(e);
}

static nb_dec *shipped(enum nbtf_tier t) {
    for (nb_dec *d = S.decs; d; d = d->next)
        if (d->source == SRC_SHIPPED && nbtf_decoder_tier(d->d) == t) return d;
    return NULL;
}

/* Which decoder entry m evaluates with; takes a reference. */
static int dec_resolve(const nbtf_material *m, nb_dec **out) {
    enum nbtf_tier t = nbtf_material_tier(m);
    uint64_t h = nbtf_material_decoder_hash(m);
    const nbtf_decoder *emb = nbtf_material_embedded_decoder(m);
    char name[48], path[1200];
    nb_dec *e = NULL;
    nbtf_decoder *d = NULL;
    int rc;
    if (emb) {
        dec_name(t, nbtf_decfile_hash(emb), name, sizeof name);
        e = dec_find(name);
        if (e && memcmp(nbtf_decoder_params_const(e->d), nbtf_decoder_params_const(emb),
                        nbtf_decoder_nparams(emb) * sizeof(float)) != 0) e = NULL;
        if (!e) {
            if ((rc = nbtf_decoder_from_params(t, nbtf_decoder_params_const(emb),
                                               nbtf_decoder_nparams(emb), &d)) != NBTF_OK) return rc;
            if (!(e = dec_add(d, SRC_EMBEDDED))) { nbtf_decoder_free(d); return nb_err(NBTF_NOMEM, "decoder entry"); }
        }
    } else if (h) {
        dec_name(t, h, name, sizeof name);
        if (!(e = dec_find(name))) {
            if ((rc = path_of(path, sizeof path, "decoders", name, ".nbd")) != NBTF_OK) return rc;
            rc = nbtf_decfile_load(path, &d);
            if (rc == NBTF_OK && nbtf_decfile_hash(d) != h) {
                nbtf_decoder_free(d);
                return nb_err(NBTF_CORRUPT, "store decoder %s does not hash to its name", name);
            }
            if (rc == NBTF_OK) {
                if (!(e = dec_add(d, SRC_STORE))) { nbtf_decoder_free(d); return nb_err(NBTF_NOMEM, "decoder entry"); }
            } else if (access(path, F_OK) == 0) {
                return rc;
            } else {
                return nb_err(NBTF_CONFLICT, "material needs decoder %s, which this server lacks; "
                              "upload it first (POST /v1/decoders) or embed it in the material", name);
            }
        }
    } else if (!(e = shipped(t))) {
        return nb_err(NBTF_CONFLICT, "material names no decoder hash and this server ships no %s "
                      "decoder; embed the decoder in the material", nbtf_tier_name(t));
    }
    e->refs++;
    *out = e;
    return NBTF_OK;
}

/* ---- materials (lock held) ---- */

/* The resident entry of one variant: label NULL or "" is the file's
 * default (an entry loaded by its label counts when it is the default). */
static nb_mat *mat_find_v(const char *name, const char *label) {
    int def = !label || !label[0];
    for (nb_mat *m = S.mats; m; m = m->next) {
        if (m->stale || strcmp(m->name, name)) continue;
        if (m->loading ? !strcmp(m->want, def ? "" : label) : def ? m->is_default : !strcmp(m->variant, label))
            return m;
    }
    return NULL;
}

static nb_mat *mat_find(const char *name) { return mat_find_v(name, NULL); }

static void mat_unlink_free(nb_mat *e) {
    for (nb_mat **pp = &S.mats; *pp; pp = &(*pp)->next)
        if (*pp == e) { *pp = e->next; break; }
    S.bytes -= e->bytes;
    dec_unref(e->dec);
    nbtf_sampler_free(e->sampler);
    nbtf_material_free(e->m);
    free(e);
}

static int scene_names(const scene *s, const char *name) {
    json_t *v;
    size_t i;
    json_array_foreach(json_object_get(s->spec, "materials"), i, v)
        if (json_is_string(v) && !strcmp(json_string_value(v), name)) return 1;
    return 0;
}

/* Scenes that name the material (any variant). */
static int scene_pins(const char *name) {
    int n = 0;
    for (scene *s = S.scenes; s; s = s->next) n += scene_names(s, name);
    return n;
}

/* The variant a scene serves name with ("" = the default). */
static const char *scene_variant(const scene *s, const char *name) {
    const char *l = json_string_value(json_object_get(json_object_get(s->choice, name), "variant"));
    return s->targeted && l ? l : "";
}

/* Scenes that pin this entry: they name it and serve it in this variant. */
static int scene_pins_entry(const nb_mat *e) {
    int n = 0;
    for (scene *s = S.scenes; s; s = s->next) {
        if (!scene_names(s, e->name)) continue;
        const char *l = scene_variant(s, e->name);
        n += l[0] ? !strcmp(l, e->variant) : e->is_default;
    }
    return n;
}

static void repin(void) {
    for (nb_mat *m = S.mats; m; m = m->next) m->pinned = m->loading ? 0 : scene_pins_entry(m);
}

static void evict(void) {
    while (S.bytes > cfg.mem_budget) {
        nb_mat *lru = NULL;
        for (nb_mat *m = S.mats; m; m = m->next)
            if (!m->refs && !m->pinned && !m->loading && (!lru || m->last_use < lru->last_use)) lru = m;
        if (!lru) break;        /* everything in use: the budget is exceeded until puts */
        mat_unlink_free(lru);
        S.evictions++;
        nb_metrics_eviction();
    }
}

static size_t mat_bytes(const nbtf_material *m) {
    nbtf_material_layout lay;
    nbtf_material_layout_get(m, &lay);
    const nbtf_decoder *emb = nbtf_material_embedded_decoder(m);
    return lay.n * sizeof(float) + (emb ? nbtf_decoder_nparams(emb) * sizeof(float) * 2 : 0) + 256;
}

/* Every resident variant of name goes (stale while in use): its file changed. */
static void mat_drop_name(const char *name) {
    for (nb_mat *m = S.mats, *nx; m; m = nx) {
        nx = m->next;
        if (m->stale || strcmp(m->name, name)) continue;
        if (m->refs == 0 && !m->loading) mat_unlink_free(m);
        else m->stale = 1;
    }
}

static void mat_insert(nb_mat *e) {
    e->next = S.mats;
    S.mats = e;
}

static int mat_notfound(const char *name);

/* Loads variant e->want of name; sets e->variant and e->is_default. */
static int load_file(const char *name, nb_mat *e, nbtf_material **out, uint64_t id[3]) {
    char path[1200];
    mapping mp;
    nbtf_variant_desc d0;
    size_t nv = 0;
    int rc;
    if ((rc = nb_store_mat_path(name, path, sizeof path)) != NBTF_OK) return rc;
    /* identity first: a file replaced while we read gives a mismatch later, never a stale hit */
    if (!file_identity(name, id) || (rc = map_file(path, &mp)) == NBTF_NOTFOUND) {
        if (!shared_reachable())
            return nb_err(NBTF_BUSY, "shared store %s is unreachable and material '%s' is not in this "
                          "replica's memory: retry (another replica may hold it)", S.shared, name);
        return mat_notfound(name);
    }
    if (rc != NBTF_OK) return rc;
    rc = nbtf_material_variants_mem(mp.p, mp.len, &d0, 1, &nv);
    if (rc == NBTF_OK) rc = nbtf_material_load_variant_mem(mp.p, mp.len, e->want, out);
    unmap_file(&mp);
    if (rc == NBTF_NOTFOUND) return nb_err(rc, "material '%s' has no variant '%s' (GET /v1/materials/%s lists them)", name, e->want, name);
    if (rc != NBTF_OK) return rc;
    const nbtf_figures *f = nbtf_material_figures(*out);
    snprintf(e->variant, sizeof e->variant, "%s", f ? f->variant : "");
    e->is_default = !e->want[0] || !strcmp(e->want, d0.label);
    return NBTF_OK;
}

int nb_store_mat_get(const char *name, nb_mat **out) { return nb_store_mat_get_variant(name, NULL, out); }

int nb_store_mat_get_variant(const char *name, const char *label, nb_mat **out) {
    nb_mat *e;
    nbtf_material *m = NULL;
    int rc;
    if (!nb_name_ok(name)) return nb_err(NBTF_INVALID, "bad material name '%s'", name);
    if (!label) label = "";
    if (strlen(label) >= sizeof e->want) return nb_err(NBTF_NOTFOUND, "material '%s' has no variant '%s'", name, label);
    pthread_mutex_lock(&S.mu);
    for (;;) {
        e = mat_find_v(name, label);
        if (!e || !e->loading) break;
        pthread_cond_wait(&S.cv, &S.mu);
    }
    if (e) {
        uint64_t id[3];
        int have = file_identity(name, id);
        if (!have && !shared_reachable()) {
            /* the shared store is away, not the material: serve what we hold */
            unreachable_note();
        } else if (!have || memcmp(id, e->file_id, sizeof id) != 0) {
            /* replaced or deleted behind our back (another replica, or by
             * hand): drop the copy, load the version that is there now */
            if (e->refs == 0) mat_unlink_free(e); else e->stale = 1;
            e = NULL;
        }
    }
    if (e) {
        e->refs++;
        e->last_use = ++S.tick;
        pthread_mutex_unlock(&S.mu);
        *out = e;
        return NBTF_OK;
    }
    if ((e = calloc(1, sizeof *e)) == NULL) { pthread_mutex_unlock(&S.mu); return nb_err(NBTF_NOMEM, "material entry"); }
    snprintf(e->name, sizeof e->name, "%s", name);
    snprintf(e->want, sizeof e->want, "%s", label);
    e->loading = 1;
    e->refs = 1;
    mat_insert(e);
    pthread_mutex_unlock(&S.mu);

    rc = load_file(name, e, &m, e->file_id);    /* without the lock: I/O and parsing */

    pthread_mutex_lock(&S.mu);
    if (rc == NBTF_OK) rc = dec_resolve(m, &e->dec);
    if (rc != NBTF_OK) {
        char d[512];
        snprintf(d, sizeof d, "%s", nbtf_errdetail());
        e->m = NULL;
        mat_unlink_free(e);
        nbtf_material_free(m);
        pthread_cond_broadcast(&S.cv);
        pthread_mutex_unlock(&S.mu);
        return nb_err(rc, "%s", d);
    }
    e->m = m;
    e->bytes = mat_bytes(m);
    S.bytes += e->bytes;
    e->loading = 0;
    e->last_use = ++S.tick;
    e->pinned = scene_pins_entry(e);
    evict();
    pthread_cond_broadcast(&S.cv);
    pthread_mutex_unlock(&S.mu);
    *out = e;
    return NBTF_OK;
}

void nb_store_mat_put(nb_mat *e) {
    if (!e) return;
    pthread_mutex_lock(&S.mu);
    if (--e->refs == 0) {
        if (e->stale) mat_unlink_free(e);
        else evict();
    }
    pthread_mutex_unlock(&S.mu);
}

const nbtf_decoder *nb_mat_decoder(const nb_mat *m) { return m->dec->d; }
const char *nb_mat_decoder_name(const nb_mat *m) { return m->dec->name; }

/* ---- JSON views ---- */

static const char *dec_source_for(const nbtf_material_info *in) {
    char name[48], path[1200];
    if (in->has_decoder) return "embedded";
    if (!in->decoder_hash) return shipped(in->tier) ? "shipped" : "missing";
    dec_name(in->tier, in->decoder_hash, name, sizeof name);
    nb_dec *d = dec_find(name);
    if (d) return src_name[d->source];
    if (path_of(path, sizeof path, "decoders", name, ".nbd") == NBTF_OK && access(path, F_OK) == 0) return "store";
    return "missing";
}

/* lock held; vd: the file's variants, the default first */
static json_t *mat_json(const char *name, const nbtf_material_info *in, const nbtf_variant_desc *vd, size_t nv) {
    char dn[48];
    nb_mat *e = mat_find(name);
    int resident = e && !e->loading;
    if (in->decoder_hash) dec_name(in->tier, in->decoder_hash, dn, sizeof dn);
    else snprintf(dn, sizeof dn, "%s", resident ? e->dec->name : nbtf_tier_name(in->tier));
    json_t *j = json_pack("{s:s, s:i, s:i, s:s, s:s, s:s, s:b, s:s, s:I, s:i, s:b, s:I, s:b, s:I, s:i, s:i, s:b, s:b, s:b}",
        "name", name, "width", (int)in->width, "height", (int)in->height,
        "tier", nbtf_tier_name(in->tier), "decoder", dn, "decoder_source", dec_source_for(in),
        "has_offset", in->has_offset, "plane_dtype", in->plane_dtype ? "f16" : "f32",
        "file_bytes", (json_int_t)in->file_bytes,
        "floats_per_texel", 18 + (in->has_offset ? 6 : 0) + (in->has_frame ? 2 : 0) + (in->hfine ? 1 : 0),
        "resident", resident, "resident_bytes", (json_int_t)(resident ? e->bytes : 0),
        "pinned", scene_pins(name) > 0, "evaluations", (json_int_t)(e ? e->evals : 0),
        "hplane_res", (int)in->hres, "hfine_res", (int)in->hfine, "has_frame", in->has_frame, "decoder_embedded", in->has_decoder,
        "fitted_mips", in->has_mips);
    json_t *vs = json_array();
    for (size_t i = 0; j && i < nv; i++) {
        nb_mat *r = mat_find_v(name, vd[i].label[0] ? vd[i].label : NULL);
        if (r && (r->loading || (i && r->is_default && !vd[i].label[0]))) r = NULL;
        json_array_append_new(vs, json_pack("{s:s, s:b, s:s, s:b, s:b, s:i, s:b, s:o}",
            "label", vd[i].label, "default", i == 0, "tier", nbtf_tier_name(vd[i].info.tier),
            "decoder_embedded", vd[i].info.has_decoder, "has_offset", vd[i].info.has_offset,
            "hplane_res", (int)vd[i].info.hres, "resident", r != NULL,
            "figures", vd[i].has_figures ? nb_figures_json(&vd[i].figures) : json_null()));
    }
    if (j) {
        json_object_set_new(j, "figures", nv && vd[0].has_figures ? nb_figures_json(&vd[0].figures) : json_null());
        json_object_set_new(j, "variants", vs);
    } else json_decref(vs);
    return j;
}

/* The info JSON of a material file's bytes (header facts and variants). */
static int info_of(const char *name, const void *buf, size_t len, json_t **out) {
    nbtf_material_info in;
    nbtf_variant_desc *vd = nb_malloc_array(16, sizeof *vd);
    size_t nv = 0;
    if (!vd) return nb_err(NBTF_NOMEM, "info");
    int rc = nbtf_material_info_mem(buf, len, &in);
    if (rc == NBTF_OK) rc = nbtf_material_variants_mem(buf, len, vd, 16, &nv);
    if (rc != NBTF_OK) { nb_free(vd); return rc; }
    pthread_mutex_lock(&S.mu);
    *out = mat_json(name, &in, vd, NB_MIN(nv, (size_t)16));
    pthread_mutex_unlock(&S.mu);
    nb_free(vd);
    return *out ? NBTF_OK : nb_err(NBTF_NOMEM, "info");
}

int nb_store_mat_info(const char *name, json_t **out) {
    char path[1200];
    mapping mp;
    int rc;
    if (!nb_name_ok(name)) return nb_err(NBTF_INVALID, "bad material name '%s'", name);
    if ((rc = nb_store_mat_path(name, path, sizeof path)) != NBTF_OK) return rc;
    if ((rc = map_file(path, &mp)) == NBTF_NOTFOUND && !shared_reachable())
        return nb_err(NBTF_BUSY, "shared store %s is unreachable: no facts of material '%s'", S.shared, name);
    if (rc != NBTF_OK)
        return rc == NBTF_NOTFOUND ? mat_notfound(name) : rc;
    rc = info_of(name, mp.p, mp.len, out);
    unmap_file(&mp);
    return rc;
}

static int cmp_str(const void *a, const void *b) { return strcmp(*(char *const *)a, *(char *const *)b); }

/* Sorted names of sub/ *.ext with valid names; *names malloc'd (free each). */
static int list_dir(const char *sub, const char *ext, char ***names, size_t *n) {
    char dir[1100];
    size_t cap = 0, el = strlen(ext);
    snprintf(dir, sizeof dir, "%s/%s", root_of(sub), sub);
    DIR *d = opendir(dir);
    struct dirent *de;
    *names = NULL;
    *n = 0;
    if (!d && !shared_reachable())
        return nb_err(NBTF_BUSY, "shared store %s is unreachable: cannot list %s", S.shared, dir);
    if (!d) return nb_err(NBTF_IOERR, "store: cannot list %s", dir);
    while ((de = readdir(d)) != NULL) {
        size_t l = strlen(de->d_name);
        if (l <= el || strcmp(de->d_name + l - el, ext) != 0) continue;
        char base[NB_NAME_MAX + 64];
        if (l - el >= sizeof base) continue;
        memcpy(base, de->d_name, l - el);
        base[l - el] = 0;
        if (!nb_name_ok(base)) continue;
        if (*n == cap) {
            cap = cap ? cap * 2 : 16;
            char **nn = realloc(*names, cap * sizeof *nn);
            if (!nn) break;
            *names = nn;
        }
        (*names)[(*n)++] = strdup(base);
    }
    closedir(d);
    if (*n) qsort(*names, *n, sizeof **names, cmp_str);
    return NBTF_OK;
}

/* NOTFOUND for material name, naming the nearest stored one when a typo
 * is likely ("demo-flor": did you mean demo-floor?). */
static int mat_notfound(const char *name) {
    char **names = NULL;
    size_t n = 0;
    const char *near = NULL;
    int rc;
    if (list_dir("materials", ".nbtf", &names, &n) == NBTF_OK)
        near = nbtf_nearest_name(name, (const char *const *)names, n);
    if (near) rc = nb_err(NBTF_NOTFOUND, "material '%s' is not in the store (did you mean %s?)", name, near);
    else rc = nb_err(NBTF_NOTFOUND, "material '%s' is not in the store", name);
    for (size_t i = 0; i < n; i++) free(names[i]);
    free(names);
    return rc;
}

static void free_names(char **names, size_t n) {
    for (size_t i = 0; i < n; i++) free(names[i]);
    free(names);
}

int nb_store_mat_list(json_t **out) {
    char **names;
    size_t n;
    int rc = list_dir("materials", ".nbtf", &names, &n);
    if (rc != NBTF_OK) return rc;
    json_t *arr = json_array();
    for (size_t i = 0; i < n; i++) {
        json_t *j = NULL;
        if (nb_store_mat_info(names[i], &j) == NBTF_OK) json_array_append_new(arr, j);
    }
    free_names(names, n);
    *out = json_pack("{s:o}", "materials", arr);
    return NBTF_OK;
}

int nb_store_mat_upload(const char *name, const void *buf, size_t len, int *created, json_t **info) {
    nbtf_material *m = NULL;
    nb_mat *e = NULL;
    char path[1200], tmp[1200];
    uint64_t id[3] = { 0 };
    int rc, synced = 0, lk = -1;
    if (!nb_name_ok(name)) return nb_err(NBTF_INVALID, "bad material name '%s' (want 1..%d of [A-Za-z0-9._-], not starting with '.')", name, NB_NAME_MAX);
    if ((rc = nbtf_material_load_mem(buf, len, &m)) != NBTF_OK) return rc;
    if ((e = calloc(1, sizeof *e)) == NULL) { nbtf_material_free(m); return nb_err(NBTF_NOMEM, "entry"); }
    /* the write and its fsync without the lock: evaluation goes on meanwhile */
    if ((rc = tmp_write("materials", name, ".nbtf", buf, len, tmp, sizeof tmp)) == NBTF_OK &&
        (rc = mat_lock(name, &lk)) != NBTF_OK)
        unlink(tmp);
    if (rc != NBTF_OK) {
        free(e);
        nbtf_material_free(m);
        return write_failed(rc);
    }
    /* the identity of our file, before any other writer can rename over
     * it (a rename keeps inode, mtime and size) */
    path_identity(tmp, id);
    pthread_mutex_lock(&S.mu);
    if ((rc = dec_resolve(m, &e->dec)) != NBTF_OK) { unlink(tmp); goto done; }
    nb_store_mat_path(name, path, sizeof path);
    *created = access(path, F_OK) != 0;
    /* rename and insert together under the lock: of two uploads of one
     * name, the file that stays is the copy that stays resident */
    if ((rc = tmp_commit(tmp, "materials", name, ".nbtf")) != NBTF_OK) { rc = write_failed(rc); goto done; }
    synced = 1;
    snprintf(e->name, sizeof e->name, "%s", name);
    e->m = m;
    e->bytes = mat_bytes(m);
    e->last_use = ++S.tick;
    e->is_default = 1;
    snprintf(e->variant, sizeof e->variant, "%s", nbtf_material_figures(m) ? nbtf_material_figures(m)->variant : "");
    memcpy(e->file_id, id, sizeof id);
    S.bytes += e->bytes;
    mat_drop_name(name);
    mat_insert(e);
    e->pinned = scene_pins_entry(e);
    evict();
done:
    if (rc != NBTF_OK) {
        if (e && e->dec) dec_unref(e->dec);
        free(e);
        nbtf_material_free(m);
    }
    pthread_mutex_unlock(&S.mu);
    if (rc != NBTF_OK) { mat_unlock(lk); return rc; }
    /* From the rename on, the new material is the one served: the answer
     * says so, whatever follows. The facts come from the bytes in hand (no
     * read that could fail), and a failed fsync of the folder -- the
     * rename's durability across a power cut is then unknown -- is a
     * success marked "durable": false, not an error that would claim the
     * old material is still there. */
    int durable = synced && sync_sub("materials") == NBTF_OK;
    mat_unlock(lk);
    if ((rc = info_of(name, buf, len, info)) != NBTF_OK) return rc;
    if (!durable) {
        nb_log("material %s: live, but the fsync of the materials folder failed (%s)", name, nbtf_errdetail());
        json_object_set_new(*info, "durable", json_false());
    }
    return NBTF_OK;
}

int nb_store_mat_delete(const char *name) {
    char path[1200];
    int rc = NBTF_OK;
    if (!nb_name_ok(name)) return nb_err(NBTF_INVALID, "bad material name '%s'", name);
    nb_store_mat_path(name, path, sizeof path);
    int lk = -1;
    if ((rc = mat_lock(name, &lk)) != NBTF_OK) return write_failed(rc);
    pthread_mutex_lock(&S.mu);
    if (unlink(path) != 0)
        rc = errno == ENOENT && shared_reachable() ? mat_notfound(name)
             : write_failed(nb_err(nb_errno_rc(errno), "unlink %s: %s", path, strerror(errno)));
    if (rc == NBTF_OK) mat_drop_name(name);     /* kept (and served) when nothing was deleted */
    pthread_mutex_unlock(&S.mu);
    if (rc == NBTF_OK && S.shared[0]) sync_sub("materials");   /* the other replicas' next stat sees it gone */
    mat_unlock(lk);
    return rc;
}

/* ---- decoders API ---- */

static json_t *dec_json(const char *name, enum nbtf_tier t, uint64_t h, size_t np, const char *src) {
    char hx[24];
    snprintf(hx, sizeof hx, "%016llx", (unsigned long long)h);
    return json_pack("{s:s, s:s, s:s, s:I, s:s, s:b}", "name", name, "tier", nbtf_tier_name(t),
                     "hash", hx, "nparams", (json_int_t)np, "source", src, "resident", dec_find(name) != NULL);
}

int nb_store_dec_upload(const char *name, const void *buf, size_t len, int *created, json_t **info) {
    nbtf_decoder *d = NULL;
    char nm[48], path[1200];
    int rc;
    if ((rc = nbtf_decfile_load_mem(buf, len, &d)) != NBTF_OK) return rc;
    uint64_t h = nbtf_decfile_hash(d);
    dec_name(nbtf_decoder_tier(d), h, nm, sizeof nm);
    if (name && strcmp(name, nm) != 0) {
        rc = nb_err(NBTF_CONFLICT, "decoder name '%s' does not match its content, which is %s", name, nm);
        goto done;
    }
    pthread_mutex_lock(&S.mu);
    nb_dec *sh = dec_find(nm);
    if (sh && sh->source == SRC_SHIPPED) {      /* the shipped one again: kept, not stored twice */
        *created = 0;
        *info = dec_json(nm, nbtf_decoder_tier(d), h, nbtf_decoder_nparams(d), "shipped");
        pthread_mutex_unlock(&S.mu);
        goto done;
    }
    path_of(path, sizeof path, "decoders", nm, ".nbd");
    *created = access(path, F_OK) != 0;
    if (*created) rc = write_failed(write_atomic("decoders", nm, ".nbd", buf, len));
    if (rc == NBTF_OK) *info = dec_json(nm, nbtf_decoder_tier(d), h, nbtf_decoder_nparams(d), "store");
    pthread_mutex_unlock(&S.mu);
done:
    nbtf_decoder_free(d);
    return rc;
}

/* name = TIER-HASH; *t, *h parsed */
static int dec_name_parse(const char *name, enum nbtf_tier *t, uint64_t *h) {
    const char *dash = strrchr(name, '-');
    char tier[16], *end;
    if (!dash || (size_t)(dash - name) >= sizeof tier || strlen(dash + 1) != 16) goto bad;
    memcpy(tier, name, (size_t)(dash - name));
    tier[dash - name] = 0;
    if (nbtf_tier_parse(tier, t) != NBTF_OK) goto bad;
    *h = strtoull(dash + 1, &end, 16);
    if (*end) goto bad;
    return NBTF_OK;
bad:
    return nb_err(NBTF_NOTFOUND, "no decoder '%s' (decoder names are TIER-HASH, 16 hex digits)", name);
}

int nb_store_dec_info(const char *name, json_t **out) {
    enum nbtf_tier t;
    uint64_t h;
    char path[1200];
    int rc;
    if ((rc = dec_name_parse(name, &t, &h)) != NBTF_OK) return rc;
    pthread_mutex_lock(&S.mu);
    nb_dec *e = dec_find(name);
    rc = NBTF_OK;
    if (e && e->source == SRC_SHIPPED) {
        *out = dec_json(name, t, h, nbtf_decoder_nparams(e->d), "shipped");
    } else if (path_of(path, sizeof path, "decoders", name, ".nbd") == NBTF_OK && access(path, F_OK) == 0) {
        *out = dec_json(name, t, h, nbtf_tier_nparams(t), "store");
    } else if (e) {
        *out = dec_json(name, t, h, nbtf_decoder_nparams(e->d), src_name[e->source]);
    } else {
        rc = nb_err(NBTF_NOTFOUND, "no decoder '%s'", name);
    }
    pthread_mutex_unlock(&S.mu);
    return rc;
}

int nb_store_dec_list(json_t **out) {
    char **names;
    size_t n;
    int rc = list_dir("decoders", ".nbd", &names, &n);
    if (rc != NBTF_OK) return rc;
    json_t *arr = json_array();
    pthread_mutex_lock(&S.mu);
    for (nb_dec *e = S.decs; e; e = e->next)
        if (e->source == SRC_SHIPPED)
            json_array_append_new(arr, dec_json(e->name, nbtf_decoder_tier(e->d), e->hash,
                                                nbtf_decoder_nparams(e->d), "shipped"));
    for (size_t i = 0; i < n; i++) {
        enum nbtf_tier t;
        uint64_t h;
        nb_dec *e = dec_find(names[i]);
        if (e && e->source == SRC_SHIPPED) continue;    /* listed once, as shipped */
        if (dec_name_parse(names[i], &t, &h) == NBTF_OK)
            json_array_append_new(arr, dec_json(names[i], t, h, nbtf_tier_nparams(t), "store"));
    }
    pthread_mutex_unlock(&S.mu);
    free_names(names, n);
    *out = json_pack("{s:o}", "decoders", arr);
    return NBTF_OK;
}

int nb_store_dec_delete(const char *name) {
    enum nbtf_tier t;
    uint64_t h;
    char path[1200];
    int rc;
    if ((rc = dec_name_parse(name, &t, &h)) != NBTF_OK) return rc;
    pthread_mutex_lock(&S.mu);
    nb_dec *e = dec_find(name);
    path_of(path, sizeof path, "decoders", name, ".nbd");
    if (e && e->source == SRC_SHIPPED) rc = nb_err(NBTF_CONFLICT, "decoder %s is shipped with the server and cannot be deleted", name);
    else if (unlink(path) != 0)
        rc = errno == ENOENT ? nb_err(NBTF_NOTFOUND, "no decoder '%s' in the store", name)
                             : nb_err(NBTF_IOERR, "unlink %s: %s", path, strerror(errno));
    pthread_mutex_unlock(&S.mu);
    return rc;
}

/* ---- scenes ---- */

static scene *scene_find(const char *name) {
    for (scene *s = S.scenes; s; s = s->next)
        if (!strcmp(s->name, name)) return s;
    return NULL;
}

/* lock held */
static json_t *scene_json(const scene *s) {
    json_t *mats = json_array(), *tiers = json_array(), *v;
    size_t i, total = 0;
    int ready = 1;
    json_t *unmet = json_array();
    json_array_foreach(json_object_get(s->spec, "materials"), i, v) {
        const char *n = json_string_value(v), *lab = scene_variant(s, n);
        nb_mat *e = mat_find_v(n, lab);
        const char *st = e && !e->loading ? "resident" : "missing";
        char path[1200];
        if (!e && nb_store_mat_path(n, path, sizeof path) == NBTF_OK && access(path, F_OK) == 0) st = "stored";
        if (strcmp(st, "resident")) ready = 0;
        if (e) total += e->bytes;
        json_t *mj = json_pack("{s:s, s:s, s:I}", "name", n, "state", st, "bytes", (json_int_t)(e ? e->bytes : 0));
        json_t *c = json_object_get(s->choice, n);
        if (c) json_object_update(mj, c);       /* variant, precision, expected figures, meets */
        if (s->targeted && c && !json_is_true(json_object_get(c, "meets"))) json_array_append_new(unmet, json_string(n));
        json_array_append_new(mats, mj);
    }
    json_array_foreach(json_object_get(s->spec, "tiers"), i, v) {
        enum nbtf_tier t;
        int ok = nbtf_tier_parse(json_string_value(v), &t) == NBTF_OK && shipped(t);
        if (!ok) ready = 0;
        json_array_append_new(tiers, json_pack("{s:s, s:s}", "tier", json_string_value(v),
                                               "state", ok ? "resident" : "missing"));
    }
    json_t *j = json_pack("{s:s, s:s, s:I, s:o, s:o}", "name", s->name, "state", ready ? "ready" : "degraded",
                          "bytes", (json_int_t)total, "materials", mats, "tiers", tiers);
    if (j && s->targeted) {
        json_t *tg = json_object();
        static const char *keys[] = { "target_db", "min_qps", "max_theta" };
        for (size_t k = 0; k < NB_COUNTOF(keys); k++)
            if (json_object_get(s->spec, keys[k])) json_object_set(tg, keys[k], json_object_get(s->spec, keys[k]));
        if (json_object_get(s->spec, "queries")) json_object_set_new(tg, "queries", json_true());
        json_object_set_new(j, "target", tg);
        json_object_set_new(j, "unmet", unmet);
    } else json_decref(unmet);
    return j;
}

static int scene_validate(json_t *spec, const char **name) {
    json_t *n = json_object_get(spec, "name"), *m = json_object_get(spec, "materials");
    json_t *t = json_object_get(spec, "tiers"), *v;
    size_t i;
    if (!json_is_string(n) || !nb_name_ok(json_string_value(n)))
        return nb_err(NBTF_INVALID, "scene: \"name\" must be a name of [A-Za-z0-9._-]");
    if (m && !json_is_array(m)) return nb_err(NBTF_INVALID, "scene: \"materials\" must be an array of names");
    if (t && !json_is_array(t)) return nb_err(NBTF_INVALID, "scene: \"tiers\" must be an array of tier names");
    if (json_array_size(m) > cfg.max_materials) return nb_err(NBTF_TOOBIG, "scene: more than %zu materials", cfg.max_materials);
    json_array_foreach(m, i, v)
        if (!json_is_string(v) || !nb_name_ok(json_string_value(v)))
            return nb_err(NBTF_INVALID, "scene: materials[%zu] is not a material name", i);
    json_array_foreach(t, i, v) {
        enum nbtf_tier tt;
        if (!json_is_string(v) || nbtf_tier_parse(json_string_value(v), &tt) != NBTF_OK)
            return nb_err(NBTF_INVALID, "scene: tiers[%zu] is not paper, medium or small", i);
    }
    *name = json_string_value(n);
    return NBTF_OK;
}

/* Loads everything the scene names, then pins it. persist = 0 at start
 * (the file is already there). */
/* The variant and precision that serve material `name` under target tg,
 * as the scene status reports it (variants.c). */
static int scene_choose(const char *name, const nb_target *tg, json_t **out) {
    char path[1200];
    mapping mp;
    nbtf_variant_desc *vd = NULL;
    size_t nv = 0;
    nb_choice c;
    int rc;
    if ((rc = nb_store_mat_path(name, path, sizeof path)) != NBTF_OK) return rc;
    if ((rc = map_file(path, &mp)) != NBTF_OK)
        return rc == NBTF_NOTFOUND ? mat_notfound(name) : rc;
    if ((vd = nb_malloc_array(16, sizeof *vd)) == NULL) { unmap_file(&mp); return nb_err(NBTF_NOMEM, "scene"); }
    rc = nbtf_material_variants_mem(mp.p, mp.len, vd, 16, &nv);
    unmap_file(&mp);
    if (rc == NBTF_OK) {
        nb_choose(vd, NB_MIN(nv, (size_t)16), tg, &c);
        *out = json_pack("{s:s, s:s, s:b, s:b}", "variant", c.variant,
                         "precision", c.prec ? nbtf_precision_name(c.prec) : "default",
                         "meets", c.meets, "figures", c.has_figures);
        if (*out && c.has_figures) {
            json_object_set_new(*out, "expected_psnr", json_real(c.psnr));
            json_object_set_new(*out, "expected_qps", json_real(c.qps));
        }
        if (!*out) rc = nb_err(NBTF_NOMEM, "scene");
    }
    nb_free(vd);
    return rc;
}

static int scene_declare(json_t *spec, int persist, int *created, json_t **status) {
    const char *name = NULL;
    json_t *m, *t, *v, *keep = NULL, *choice = NULL;
    nb_mat **hs = NULL;
    nb_target tg;
    size_t i, nm = 0, total = 0;
    int rc;
    if ((rc = scene_validate(spec, &name)) != NBTF_OK) return rc;
    if ((rc = nb_target_parse(spec, &tg)) != NBTF_OK) return rc;
    m = json_object_get(spec, "materials");
    t = json_object_get(spec, "tiers");
    json_array_foreach(t, i, v) {
        enum nbtf_tier tt;
        nbtf_tier_parse(json_string_value(v), &tt);
        pthread_mutex_lock(&S.mu);
        int have = shipped(tt) != NULL;
        pthread_mutex_unlock(&S.mu);
        if (!have) return nb_err(NBTF_NOTFOUND, "scene: this server ships no %s decoder", json_string_value(v));
    }
    if ((hs = calloc(json_array_size(m) + 1, sizeof *hs)) == NULL) return nb_err(NBTF_NOMEM, "scene");
    if ((choice = json_object()) == NULL) { rc = nb_err(NBTF_NOMEM, "scene"); goto done; }
    json_array_foreach(m, i, v) {
        json_t *c = NULL;
        const char *mn = json_string_value(v);
        if (tg.any) {
            if ((rc = scene_choose(mn, &tg, &c)) != NBTF_OK) goto done;
            json_object_set_new(choice, mn, c);
        }
        if ((rc = nb_store_mat_get_variant(mn, c ? json_string_value(json_object_get(c, "variant")) : NULL, &hs[nm])) != NBTF_OK)
            goto done;
        total += hs[nm++]->bytes;
    }
    if (total > cfg.mem_budget) {
        rc = nb_err(NBTF_TOOBIG, "scene needs %zu bytes resident, store.mem_budget is %zu", total, cfg.mem_budget);
        goto done;
    }
    keep = json_pack("{s:s, s:O, s:O}", "name", name, "materials", m ? m : json_array(), "tiers", t ? t : json_array());
    if (!m) json_decref(json_object_get(keep, "materials"));
    if (!t) json_decref(json_object_get(keep, "tiers"));
    if (!keep) { rc = nb_err(NBTF_NOMEM, "scene"); goto done; }
    static const char *tkeys[] = { "target_db", "min_qps", "max_theta", "queries" };
    for (size_t k = 0; k < NB_COUNTOF(tkeys); k++)
        if (json_object_get(spec, tkeys[k])) json_object_set(keep, tkeys[k], json_object_get(spec, tkeys[k]));
    pthread_mutex_lock(&S.mu);
    if (persist) {
        char *txt = json_dumps(keep, JSON_INDENT(1));
        rc = txt ? write_atomic("scenes", name, ".json", txt, strlen(txt)) : nb_err(NBTF_NOMEM, "scene");
        free(txt);
    }
    if (rc == NBTF_OK) {
        scene *s = scene_find(name);
        *created = !s;
        if (!s && (s = calloc(1, sizeof *s)) != NULL) {
            snprintf(s->name, sizeof s->name, "%s", name);
            s->next = S.scenes;
            S.scenes = s;
        }
        if (!s) rc = nb_err(NBTF_NOMEM, "scene");
        else {
            json_decref(s->spec);
            json_decref(s->choice);
            s->spec = keep;
            s->choice = choice;
            s->targeted = tg.any;
            keep = choice = NULL;
            repin();
            /* only the chosen variant stays: the others of these materials go
             * unless another scene pins them or a request holds them */
            for (size_t k = 0; k < nm; k++)
                for (nb_mat *e = S.mats, *nx; e; e = nx) {
                    nx = e->next;
                    if (e != hs[k] && !e->stale && !e->loading && !e->refs && !e->pinned && !strcmp(e->name, hs[k]->name))
                        mat_unlink_free(e);
                }
            *status = scene_json(s);
        }
    }
    pthread_mutex_unlock(&S.mu);
done:
    json_decref(keep);
    json_decref(choice);
    for (i = 0; i < nm; i++) nb_store_mat_put(hs[i]);
    free(hs);
    return rc;
}

int nb_store_scene_put(json_t *spec, int *created, json_t **status) {
    return scene_declare(spec, 1, created, status);
}

int nb_store_scene_get(const char *name, json_t **status) {
    int rc = NBTF_OK;
    pthread_mutex_lock(&S.mu);
    scene *s = scene_find(name);
    if (s) *status = scene_json(s);
    else rc = nb_err(NBTF_NOTFOUND, "no scene '%s'", name);
    pthread_mutex_unlock(&S.mu);
    return rc;
}

int nb_store_scene_choice(const char *sname, const char *name, char *label, size_t cap,
                          enum nbtf_precision *prec) {
    int rc = NBTF_OK;
    pthread_mutex_lock(&S.mu);
    scene *s = scene_find(sname);
    label[0] = 0;
    *prec = NBTF_PREC_DEFAULT;
    if (!s) rc = nb_err(NBTF_NOTFOUND, "no scene '%s' (POST /v1/scenes declares one)", sname);
    else if (s->targeted && scene_names(s, name)) {
        json_t *c = json_object_get(s->choice, name);
        snprintf(label, cap, "%s", scene_variant(s, name));
        const char *p = json_string_value(json_object_get(c, "precision"));
        if (p && strcmp(p, "default")) nbtf_precision_parse(p, prec);
    }
    pthread_mutex_unlock(&S.mu);
    return rc;
}

int nb_store_scene_list(json_t **out) {
    json_t *arr = json_array();
    pthread_mutex_lock(&S.mu);
    for (scene *s = S.scenes; s; s = s->next) json_array_append_new(arr, scene_json(s));
    pthread_mutex_unlock(&S.mu);
    *out = json_pack("{s:o}", "scenes", arr);
    return NBTF_OK;
}

int nb_store_scene_delete(const char *name) {
    char path[1200];
    int rc = NBTF_OK;
    pthread_mutex_lock(&S.mu);
    scene **pp = &S.scenes;
    while (*pp && strcmp((*pp)->name, name)) pp = &(*pp)->next;
    if (!*pp) rc = nb_err(NBTF_NOTFOUND, "no scene '%s'", name);
    else {
        scene *s = *pp;
        *pp = s->next;
        json_decref(s->spec);
        json_decref(s->choice);
        free(s);
        path_of(path, sizeof path, "scenes", name, ".json");
        unlink(path);
        repin();
        evict();
    }
    pthread_mutex_unlock(&S.mu);
    return rc;
}

/* ---- open / close ---- */

static int mkdir_p(const char *path) {
    char tmp[1100];
    snprintf(tmp, sizeof tmp, "%s", path);
    for (char *p = tmp + 1; *p; p++)
        if (*p == '/') { *p = 0; mkdir(tmp, 0755); *p = '/'; }
    if (mkdir(tmp, 0755) != 0 && errno != EEXIST)
        return nb_err(nb_errno_rc(errno), "cannot create %s: %s", path, strerror(errno));
    return NBTF_OK;
}

static void clean_tmp(const char *root) {
    char dir[1100], p[1400];
    snprintf(dir, sizeof dir, "%s/tmp", root);
    DIR *d = opendir(dir);
    struct dirent *de;
    if (!d) return;
    time_t now = time(NULL);
    struct stat st;
    /* only old leftovers: replicas sharing a store write here too */
    while ((de = readdir(d)) != NULL) {
        if (de->d_name[0] == '.') continue;
        snprintf(p, sizeof p, "%s/%s", dir, de->d_name);
        if (stat(p, &st) == 0 && now - st.st_mtime > 600) unlink(p);
    }
    closedir(d);
}

static void load_shipped(void) {
    char exe[1024], *slash;
    ssize_t n = readlink("/proc/self/exe", exe, sizeof exe - 1);
    exe[n > 0 ? n : 0] = 0;
    if ((slash = strrchr(exe, '/')) != NULL) *slash = 0;
    if (cfg.models[0]) setenv("NBTF_MODELS", cfg.models, 1);
    for (int t = NBTF_TIER_PAPER; t <= NBTF_TIER_SMALL; t++) {
        nbtf_decoder *d = NULL;
        if (nbtf_decfile_find((enum nbtf_tier)t, exe[0] ? exe : NULL, &d) != NBTF_OK) continue;
        nb_dec *e = dec_add(d, SRC_SHIPPED);
        if (e) nb_log("shipped decoder %s", e->name);
        else nbtf_decoder_free(d);
    }
}

static void load_scenes(void) {
    char **names;
    size_t n;
    if (list_dir("scenes", ".json", &names, &n) != NBTF_OK) return;
    for (size_t i = 0; i < n; i++) {
        char path[1200];
        json_error_t e;
        json_t *spec, *st = NULL;
        int created;
        path_of(path, sizeof path, "scenes", names[i], ".json");
        if (!(spec = json_load_file(path, JSON_REJECT_DUPLICATES, &e))) {
            nb_log("scene %s: bad file: %s", names[i], e.text);
            continue;
        }
        if (scene_declare(spec, 0, &created, &st) != NBTF_OK)
            nb_log("scene %s: not re-pinned: %s", names[i], nbtf_errdetail());
        else nb_log("scene %s re-pinned", names[i]);
        json_decref(st);
        json_decref(spec);
    }
    free_names(names, n);
}

/* One daemon per store: two would both recover and run the same job, and
 * race on every file. STORE/lock is held with flock for the life of the
 * process (the kernel drops it when the process dies, however it dies)
 * and holds the holder's pid, for the message. */
static int lock_fd = -1;

static int store_lock(const char *dir) {
    char p[1200], pid[32] = "";
    snprintf(p, sizeof p, "%s/lock", dir);
    /* the lock is held through a read-only descriptor: a daemon holds no
     * file of the store open for writing while idle, so an operator can
     * remount the store read-only under it (it then answers 503 readonly) */
    int wfd = open(p, O_WRONLY | O_CREAT | O_CLOEXEC, 0644);
    if (wfd < 0) return nb_err(nb_errno_rc(errno), "cannot open %s: %s", p, strerror(errno));
    close(wfd);
    int fd = open(p, O_RDONLY | O_CLOEXEC);
    if (fd < 0) return nb_err(NBTF_IOERR, "cannot open %s: %s", p, strerror(errno));
    if (flock(fd, LOCK_EX | LOCK_NB) != 0) {
        int e = errno;
        ssize_t k = pread(fd, pid, sizeof pid - 1, 0);
        pid[k > 0 ? k : 0] = 0;
        pid[strcspn(pid, "\r\n")] = 0;
        close(fd);
        if (e == EWOULDBLOCK)
            return nb_err(NBTF_CONFLICT, "store %s is in use by another nbtfd (pid %s, %s): one daemon per store",
                          dir, pid[0] ? pid : "unknown", p);
        return nb_err(NBTF_IOERR, "cannot lock %s: %s", p, strerror(e));
    }
    int n = snprintf(pid, sizeof pid, "%ld\n", (long)getpid());
    wfd = open(p, O_WRONLY | O_TRUNC | O_CLOEXEC);
    if (wfd < 0 || write(wfd, pid, (size_t)n) != n) nb_log("cannot write the pid into %s", p);
    if (wfd >= 0) close(wfd);
    lock_fd = fd;
    return NBTF_OK;
}

/* The cluster's shared store (store.shared): created by the first replica
 * that finds it missing, with the demo materials. Replicas starting
 * together take a lock for it (".create" is no material name), so the
 * demo files, whose temporary names are fixed, are written by one. */
static int shared_open(int demo) {
    char p[1200];
    int rc;
    static const char *subs[] = { "", "/materials", "/decoders", "/tmp", "/locks" };
    for (size_t i = 0; i < NB_COUNTOF(subs); i++) {
        char d[1100];
        snprintf(d, sizeof d, "%s%s", S.shared, subs[i]);
        if ((rc = mkdir_p(d)) != NBTF_OK) return shared_err(rc);
    }
    clean_tmp(S.shared);
    /* replicas starting together create it once: the first to take the
     * lock writes the demo materials and the marker, the others find it */
    int lk = -1;
    if ((rc = mat_lock(".create", &lk)) != NBTF_OK) return shared_err(rc);
    snprintf(p, sizeof p, "%s/store.json", S.shared);
    if (access(p, F_OK) != 0) {
        const char *txt = "{\"format\": \"nbtf-shared-store-1\"}\n";
        if (demo && (rc = nb_demo_write(NULL)) == NBTF_OK)
            nb_log("new shared store %s: wrote the demo materials", S.shared);
        if (rc == NBTF_OK && (rc = nbtf_file_write_atomic(p, txt, strlen(txt))) != NBTF_OK)
            rc = nb_err(rc, "cannot write %s", p);
    }
    mat_unlock(lk);
    return rc;
}

int nb_store_open(const char *dir, int demo) {
    char p[1200];
    int rc, fresh;
    snprintf(S.dir, sizeof S.dir, "%s", dir);
    snprintf(S.shared, sizeof S.shared, "%s", cfg.store_shared);
    if ((rc = mkdir_p(dir)) != NBTF_OK || (rc = store_lock(dir)) != NBTF_OK) return rc;
    snprintf(p, sizeof p, "%s/store.json", dir);
    fresh = access(p, F_OK) != 0;
    static const char *subs[] = { "", "/materials", "/decoders", "/scenes", "/jobs", "/tmp" };
    for (size_t i = 0; i < NB_COUNTOF(subs); i++) {
        char d[1100];
        snprintf(d, sizeof d, "%s%s", dir, subs[i]);
        if ((rc = mkdir_p(d)) != NBTF_OK) return rc;
    }
    clean_tmp(S.dir);
    if (S.shared[0] && (rc = shared_open(demo)) != NBTF_OK) return rc;
    load_shipped();
    if (fresh) {
        const char *txt = "{\"format\": \"nbtf-store-1\"}\n";
        if (demo && !S.shared[0]) {     /* a cluster's demo materials are the shared store's */
            char mp[1200];
            nb_store_mat_path("demo", mp, sizeof mp);
            if ((rc = nb_demo_write(mp)) != NBTF_OK) return rc;
            nb_log("new store %s: wrote the demo material", dir);
        }
        if ((rc = nbtf_file_write_atomic(p, txt, strlen(txt))) != NBTF_OK)
            return nb_err(rc, "cannot write %s", p);
    }
    load_scenes();
    return NBTF_OK;
}

void nb_store_close(void) {
    pthread_mutex_lock(&S.mu);
    while (S.scenes) {
        scene *s = S.scenes;
        S.scenes = s->next;
        json_decref(s->spec);
        json_decref(s->choice);
        free(s);
    }
    while (S.mats) mat_unlink_free(S.mats);
    while (S.decs) {
        nb_dec *d = S.decs;
        S.decs = d->next;
        nbtf_decoder_free(d->d);
        free(d);
    }
    S.bytes = 0;
    pthread_mutex_unlock(&S.mu);
}

void nb_store_stats(size_t *bytes, int *nmat, int *ndec, uint64_t *evictions) {
    int a = 0, b = 0;
    pthread_mutex_lock(&S.mu);
    for (nb_mat *m = S.mats; m; m = m->next) a += !m->loading && !m->stale;
    for (nb_dec *d = S.decs; d; d = d->next) b++;
    *bytes = S.bytes;
    *evictions = S.evictions;
    pthread_mutex_unlock(&S.mu);
    *nmat = a;
    *ndec = b;
}
