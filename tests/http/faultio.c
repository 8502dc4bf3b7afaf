/* faultio.c -- an LD_PRELOAD shim for I/O fault loops against a real nbtfd
 * (tests/http/test_store_faults.c). It makes the n-th file operation on a
 * path under $NBTF_FAULT_DIR fail with EIO, once, and says which:
 *
 *   $NBTF_FAULT_CTL  a file the test rewrites with "GEN N [SKIP]": from then
 *                    on, operation number N (0-based, counted afresh for
 *                    each new GEN) fails; N = -1 turns faults off; paths
 *                    under SKIP are neither counted nor failed (the I/O of
 *                    a job running in the background);
 *                    "GEN -2 ERRNO": from then on every write, flush,
 *                    fsync, rename and file creation under the folder
 *                    fails with errno ERRNO (28 ENOSPC: a full disk; 30
 *                    EROFS: a read-only store), reads still work;
 *   $NBTF_FAULT_LOG  gets one line "GEN KIND PATH" for each fault injected.
 *
 * Operations counted: creating or opening a file (open, openat, mkstemp,
 * fopen; kind "create" when opened for writing, else "open"), mkdir,
 * write, pwrite, read, pread, fputs, fwrite, fflush, fsync, fdatasync (a
 * directory's too) and rename. The daemon is never changed:
 * the same binary runs with and without the shim. */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#define FD_MAX 65536
static char *fd_path[FD_MAX];           /* paths of fds opened under the folder */
static pthread_mutex_t mu = PTHREAD_MUTEX_INITIALIZER;
static long gen = -1, target = -1, count;
static int all_errno;                   /* target -2: the errno of every write */
static char skip[1024];
static int fired;

static int (*r_open)(const char *, int, ...);
static int (*r_openat)(int, const char *, int, ...);
static int (*r_mkstemp)(char *);
static FILE *(*r_fopen)(const char *, const char *);
static int (*r_close)(int);
static int (*r_fclose)(FILE *);
static ssize_t (*r_write)(int, const void *, size_t);
static ssize_t (*r_pwrite)(int, const void *, size_t, off_t);
static ssize_t (*r_read)(int, void *, size_t);
static ssize_t (*r_pread)(int, void *, size_t, off_t);
static int (*r_fputs)(const char *, FILE *);
static size_t (*r_fwrite)(const void *, size_t, size_t, FILE *);
static int (*r_fflush)(FILE *);
static int (*r_fsync)(int);
static int (*r_fdatasync)(int);
static int (*r_rename)(const char *, const char *);
static int (*r_mkdir)(const char *, mode_t);

__attribute__((constructor)) static void init(void) {
    r_open = dlsym(RTLD_NEXT, "open");
    r_openat = dlsym(RTLD_NEXT, "openat");
    r_mkstemp = dlsym(RTLD_NEXT, "mkstemp");
    r_fopen = dlsym(RTLD_NEXT, "fopen");
    r_close = dlsym(RTLD_NEXT, "close");
    r_fclose = dlsym(RTLD_NEXT, "fclose");
    r_write = dlsym(RTLD_NEXT, "write");
    r_pwrite = dlsym(RTLD_NEXT, "pwrite");
    r_read = dlsym(RTLD_NEXT, "read");
    r_pread = dlsym(RTLD_NEXT, "pread");
    r_fputs = dlsym(RTLD_NEXT, "fputs");
    r_fwrite = dlsym(RTLD_NEXT, "fwrite");
    r_fflush = dlsym(RTLD_NEXT, "fflush");
    r_fsync = dlsym(RTLD_NEXT, "fsync");
    r_fdatasync = dlsym(RTLD_NEXT, "fdatasync");
    r_rename = dlsym(RTLD_NEXT, "rename");
    r_mkdir = dlsym(RTLD_NEXT, "mkdir");
}

static int under(const char *path) {
    const char *d = getenv("NBTF_FAULT_DIR");
    size_t n = d ? strlen(d) : 0;
    return path && n && !strncmp(path, d, n) && (path[n] == '/' || path[n] == 0);
}

/* 1: this operation fails (errno EIO). Reads the control file each time:
 * a test arms a fault between two requests without signalling the daemon. */
static int inject(const char *kind, const char *path) {
    const char *ctl = getenv("NBTF_FAULT_CTL"), *log = getenv("NBTF_FAULT_LOG");
    char buf[1100] = "";
    int hit = 0;
    if (!ctl || !r_open) return 0;
    pthread_mutex_lock(&mu);
    int fd = r_open(ctl, O_RDONLY | O_CLOEXEC);
    if (fd >= 0) {
        ssize_t k = r_read(fd, buf, sizeof buf - 1);
        buf[k > 0 ? k : 0] = 0;
        r_close(fd);
    }
    long g = -1, n = -1;
    char sk[1024] = "";
    if (sscanf(buf, "%ld %ld %1023s", &g, &n, sk) >= 2 && g != gen) {
        gen = g; target = n; count = 0; fired = 0;
        all_errno = n == -2 ? atoi(sk) : 0;
        snprintf(skip, sizeof skip, "%s", n == -2 ? "" : sk);
    }
    if (target == -2) {
        int w = strcmp(kind, "read") && strcmp(kind, "open");
        pthread_mutex_unlock(&mu);
        if (w) errno = all_errno ? all_errno : EIO;
        return w;
    }
    size_t sl = strlen(skip);
    if (sl && path && !strncmp(path, skip, sl)) { pthread_mutex_unlock(&mu); return 0; }
    if (target >= 0 && !fired && count++ == target) {
        fired = hit = 1;
        if (log && (fd = r_open(log, O_WRONLY | O_APPEND | O_CREAT | O_CLOEXEC, 0644)) >= 0) {
            char line[1400];
            int l = snprintf(line, sizeof line, "%ld %s %s\n", gen, kind, path ? path : "?");
            if (r_write(fd, line, (size_t)l) < 0) {}
            r_close(fd);
        }
    }
    pthread_mutex_unlock(&mu);
    if (hit) errno = EIO;
    return hit;
}

static void remember(int fd, const char *path) {
    if (fd < 0 || fd >= FD_MAX) return;
    free(fd_path[fd]);
    fd_path[fd] = under(path) ? strdup(path) : NULL;
}

static const char *fdp(int fd) { return fd >= 0 && fd < FD_MAX ? fd_path[fd] : NULL; }

int open(const char *path, int flags, ...) {
    mode_t mode = 0;
    if (flags & (O_CREAT | O_TMPFILE)) { va_list a; va_start(a, flags); mode = va_arg(a, mode_t); va_end(a); }
    if (under(path) && inject(flags & (O_WRONLY | O_RDWR | O_CREAT) ? "create" : "open", path)) return -1;
    int fd = r_open(path, flags, mode);
    remember(fd, path);
    return fd;
}
int open64(const char *path, int flags, ...) __attribute__((alias("open")));

int openat(int dirfd, const char *path, int flags, ...) {
    mode_t mode = 0;
    if (flags & (O_CREAT | O_TMPFILE)) { va_list a; va_start(a, flags); mode = va_arg(a, mode_t); va_end(a); }
    if (under(path) && inject(flags & (O_WRONLY | O_RDWR | O_CREAT) ? "create" : "open", path)) return -1;
    int fd = r_openat(dirfd, path, flags, mode);
    remember(fd, path);
    return fd;
}

int mkstemp(char *tmpl) {
    if (under(tmpl) && inject("create", tmpl)) return -1;
    int fd = r_mkstemp(tmpl);
    remember(fd, tmpl);
    return fd;
}

FILE *fopen(const char *path, const char *mode) {
    if (under(path) && inject(strpbrk(mode, "wa+") ? "create" : "open", path)) return NULL;
    FILE *f = r_fopen(path, mode);
    if (f) remember(fileno(f), path);
    return f;
}
FILE *fopen64(const char *path, const char *mode) __attribute__((alias("fopen")));

int close(int fd) {
    if (fd >= 0 && fd < FD_MAX && fd_path[fd]) { free(fd_path[fd]); fd_path[fd] = NULL; }
    return r_close(fd);
}

int fclose(FILE *f) {
    int fd = f ? fileno(f) : -1;
    if (fd >= 0 && fd < FD_MAX && fd_path[fd]) { free(fd_path[fd]); fd_path[fd] = NULL; }
    return r_fclose(f);
}

ssize_t write(int fd, const void *b, size_t n) {
    if (fdp(fd) && inject("write", fdp(fd))) return -1;
    return r_write(fd, b, n);
}
ssize_t pwrite(int fd, const void *b, size_t n, off_t o) {
    if (fdp(fd) && inject("write", fdp(fd))) return -1;
    return r_pwrite(fd, b, n, o);
}
ssize_t read(int fd, void *b, size_t n) {
    if (fdp(fd) && inject("read", fdp(fd))) return -1;
    return r_read(fd, b, n);
}
ssize_t pread(int fd, void *b, size_t n, off_t o) {
    if (fdp(fd) && inject("read", fdp(fd))) return -1;
    return r_pread(fd, b, n, o);
}
int fputs(const char *s, FILE *f) {
    if (fdp(fileno(f)) && inject("write", fdp(fileno(f)))) return EOF;
    return r_fputs(s, f);
}
size_t fwrite(const void *b, size_t sz, size_t n, FILE *f) {
    if (f && fdp(fileno(f)) && inject("write", fdp(fileno(f)))) return 0;
    return r_fwrite(b, sz, n, f);
}
int fflush(FILE *f) {
    if (f && fdp(fileno(f)) && inject("flush", fdp(fileno(f)))) return EOF;
    return r_fflush(f);
}
int fsync(int fd) {
    if (fdp(fd) && inject("fsync", fdp(fd))) return -1;
    return r_fsync(fd);
}
int fdatasync(int fd) {
    if (fdp(fd) && inject("fsync", fdp(fd))) return -1;
    return r_fdatasync(fd);
}
int rename(const char *a, const char *b) {
    if (under(a) && inject("rename", a)) return -1;
    return r_rename(a, b);
}
int mkdir(const char *path, mode_t mode) {
    if (under(path) && inject("mkdir", path)) return -1;
    return r_mkdir(path, mode);
}
