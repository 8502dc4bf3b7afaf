# nbtf -- the one build entry point.
#   make            bin/nbtf, lib/libnbtf.a
#   make test       build and run every test (tests/run.sh)
#   make bench      benchmarks (not part of make test)
#   make asan|ubsan the tests under AddressSanitizer / UBSan (own build dirs)
#   make fuzz       the libFuzzer harnesses of tests/fuzz (clang; not in make test)
#   make mutate     deliberate bugs that the tests must catch (tests/mutate.sh)
#   make install PREFIX=/usr/local   (binaries, libraries, headers, models, web pages, docs)
#
# No -march=native and no -ffast-math: files named *_avx2.c, *_avx512.c and
# *_avx512bf16.c are compiled with their ISA's flags and chosen at run time (core/cpu.c).

PREFIX  ?= /usr/local
BUILD   ?= build/release
OPT     ?= -O2
SAN     ?=
# extra -D defines, for ablation builds only (models/ablate.sh)
XDEFS   ?=
CC      ?= cc

PKGS    := OpenEXR libpng libjpeg
NET_PKGS := libmicrohttpd jansson libcurl libarchive
CFLAGS  := $(OPT) -g -std=gnu11 -Wall -Wextra -Wshadow -Wno-unused-parameter \
           -fopenmp -fPIC -Icore -Iproto -Iclient/lib $(SAN) $(XDEFS) \
           $(shell pkg-config --cflags $(PKGS) $(NET_PKGS))
LDLIBS  := $(shell pkg-config --libs $(PKGS)) -fopenmp -lm -lpthread
NET_LIBS := $(shell pkg-config --libs $(NET_PKGS))
LDFLAGS := $(SAN)

ISA_avx2   := -mavx2 -mfma -mf16c
ISA_avx512 := -mavx512f -mavx512bw -mavx512dq -mavx512vl -mfma -mf16c
ISA_avx512bf16 := $(ISA_avx512) -mavx512bf16

CORE_SRC  := $(wildcard core/*.c) $(wildcard proto/*.c)
CLI_SRC   := $(wildcard client/cli/*.c)
SRV_SRC   := $(wildcard server/*.c)
CLIB_SRC  := $(wildcard client/lib/*.c)
TEST_SRC  := $(wildcard tests/unit/test_*.c tests/http/test_*.c tests/faults/test_*.c)

CORE_OBJ  := $(CORE_SRC:%.c=$(BUILD)/%.o)
CLI_OBJ   := $(CLI_SRC:%.c=$(BUILD)/%.o)
SRV_OBJ   := $(SRV_SRC:%.c=$(BUILD)/%.o)
CLIB_OBJ  := $(CLIB_SRC:%.c=$(BUILD)/%.o)
TEST_BIN  := $(patsubst %.c,$(BUILD)/tests/%,$(notdir $(TEST_SRC)))
# libFuzzer harnesses: each also builds with $(CC) as tests/test_fuzz_NAME,
# which replays tests/fuzz/corpus/NAME/ in make test (see make fuzz)
FUZZ_SRC  := $(wildcard tests/fuzz/fuzz_*.c)
TEST_BIN  += $(patsubst tests/fuzz/fuzz_%.c,$(BUILD)/tests/test_fuzz_%,$(FUZZ_SRC))
# hiredis is linked into nbtfd alone: its main picks the Redis job queue
# (server/jobq.h), so the harnesses that link the server's objects skip it
SRV_LIB_OBJ = $(filter-out $(BUILD)/server/main.o $(BUILD)/server/jobq_redis.o,$(SRV_OBJ))
SRV_LIBS := $(shell pkg-config --libs hiredis)

LIB := $(BUILD)/lib/libnbtf.a
CLIB := $(BUILD)/lib/libnbtfclient.a
# The shared client library: it links libcurl, jansson and pthreads only (not
# libnbtf), exports only nbtfc_* (client/lib/nbtfc.map); SONAME = ABI major.
CLIB_SONAME := libnbtfclient.so.0
CLIB_SO := $(BUILD)/lib/$(CLIB_SONAME).2.0
NBTF := $(BUILD)/bin/nbtf
NBTFD := $(if $(SRV_SRC),$(BUILD)/bin/nbtfd)
# the load generator (tests/load/nbtf_load.c, docs/LOAD.md): libnbtfclient only
NBTF_LOAD := $(BUILD)/bin/nbtf_load

.PHONY: all test bench asan ubsan fuzz fuzz-objs install clean models mutate study FORCE
.DEFAULT_GOAL := all

# Objects depend on the flags they were built with: a build folder once
# filled with other flags (-O0, a sanitizer) is rebuilt, not silently reused.
FLAGS_STAMP := $(BUILD)/.flags
FLAGS_NOW   := $(CC) $(CFLAGS) $(ISA_avx2) $(ISA_avx512) $(ISA_avx512bf16) $(LDFLAGS)
$(FLAGS_STAMP): FORCE
	@mkdir -p $(BUILD)
	@echo '$(FLAGS_NOW)' | cmp -s - $@ || echo '$(FLAGS_NOW)' > $@
all: $(LIB) $(CLIB) $(CLIB_SO) $(NBTF) $(NBTFD) $(NBTF_LOAD) $(TEST_BIN)
	@mkdir -p bin lib
	@ln -sf ../$(NBTF) bin/nbtf
	@$(if $(NBTFD),ln -sf ../$(NBTFD) bin/nbtfd)
	@ln -sf ../$(LIB) lib/libnbtf.a
	@ln -sf ../$(CLIB) lib/libnbtfclient.a
	@ln -sf ../$(CLIB_SO) lib/$(CLIB_SONAME) && ln -sf $(CLIB_SONAME) lib/libnbtfclient.so

$(BUILD)/%_avx2.o: %_avx2.c $(FLAGS_STAMP)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(ISA_avx2) -MMD -MP -c $< -o $@

$(BUILD)/%_avx512.o: %_avx512.c $(FLAGS_STAMP)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(ISA_avx512) -MMD -MP -c $< -o $@

# bitwise equal to the scalar lookups it replaces: no fused multiply-adds
$(BUILD)/core/lookup_avx512.o: CFLAGS += -ffp-contract=off

$(BUILD)/%_avx512bf16.o: %_avx512bf16.c $(FLAGS_STAMP)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(ISA_avx512bf16) -MMD -MP -c $< -o $@

$(BUILD)/%.o: %.c $(FLAGS_STAMP)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -MMD -MP -c $< -o $@

$(LIB): $(CORE_OBJ)
	@mkdir -p $(dir $@)
	rm -f $@ && ar rcs $@ $^

$(CLIB): $(CLIB_OBJ)
	@mkdir -p $(dir $@)
	rm -f $@ && ar rcs $@ $^

$(CLIB_SO): $(CLIB_OBJ) client/lib/nbtfc.map
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) -shared -Wl,-soname,$(CLIB_SONAME) -Wl,--version-script=client/lib/nbtfc.map \
	    -o $@ $(CLIB_OBJ) $(shell pkg-config --libs libcurl jansson) -lpthread

$(NBTF): $(CLI_OBJ) $(CLIB) $(LIB)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) -o $@ $(CLI_OBJ) $(CLIB) $(LIB) $(LDLIBS) $(NET_LIBS)

$(BUILD)/bin/nbtfd: $(SRV_OBJ) $(LIB)
	@mkdir -p $(dir $@)
	$(CC) $(LDFLAGS) -o $@ $(SRV_OBJ) $(LIB) $(LDLIBS) $(NET_LIBS) $(SRV_LIBS)

$(NBTF_LOAD): tests/load/nbtf_load.c $(CLIB) $(FLAGS_STAMP)
	@mkdir -p $(dir $@)
	@mkdir -p $(BUILD)/tests
	$(CC) $(CFLAGS) -MMD -MP -MF $(BUILD)/tests/nbtf_load.d -o $@ $< $(CLIB) $(LDFLAGS) $(NET_LIBS) -lm -lpthread

# Unit tests (tests/unit) and integration tests against a real nbtfd (tests/http).
$(BUILD)/tests/%: tests/unit/%.c $(CLIB) $(LIB) tests/harness.h tests/tmpdir.h
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -Itests -MMD -MP -o $@ $< $(CLIB) $(LIB) $(LDFLAGS) $(LDLIBS) $(NET_LIBS)

$(BUILD)/tests/%: tests/http/%.c $(CLIB) $(LIB) tests/harness.h $(NBTFD)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -Itests -MMD -MP -o $@ $< $(CLIB) $(LIB) $(LDFLAGS) $(LDLIBS) $(NET_LIBS)

$(BUILD)/tests/%: tests/faults/%.c $(CLIB) $(LIB) tests/harness.h $(NBTFD)
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -Itests -MMD -MP -o $@ $< $(CLIB) $(LIB) $(LDFLAGS) $(LDLIBS) $(NET_LIBS)

$(BUILD)/tests/test_fuzz_%: tests/fuzz/fuzz_%.c tests/fuzz/replay.c tests/fuzz/fuzz_util.h $(SRV_LIB_OBJ) $(LIB) server/nbtfd.h server/jobs.h
	@mkdir -p $(dir $@)
	$(CC) $(CFLAGS) -Iserver -MMD -MP -o $@ $< tests/fuzz/replay.c $(SRV_LIB_OBJ) $(LIB) $(LDFLAGS) $(LDLIBS) $(NET_LIBS)

# make fuzz: the harnesses under libFuzzer + ASan + UBSan (clang: install it
# with deploy/install-deps.sh --fuzz). The core and server objects are built
# again with clang and coverage instrumentation under build/fuzz/obj (a
# harness over an uninstrumented parser would fuzz blind). Each harness runs
# FUZZ_SECONDS under nice from its committed corpus plus the seeds its
# fuzz_seed writes (valid files too large to commit); FUZZ=name picks some.
# An input that crashes one is left in build/fuzz/ -- copy it into
# tests/fuzz/corpus/NAME/ so that make test replays it.
FUZZ_CC      ?= clang
FUZZ_SECONDS ?= 120
FUZZ         ?= $(patsubst tests/fuzz/fuzz_%.c,%,$(FUZZ_SRC))
FUZZ_OBJ     := build/fuzz/obj
FUZZ_SAN     := -fsanitize=address,undefined -fno-sanitize-recover=undefined
FUZZ_FLAGS   := -g -O1 -std=gnu11 -fopenmp $(FUZZ_SAN) -fsanitize=fuzzer \
                -Icore -Iproto -Iclient/lib -Iserver $(shell pkg-config --cflags $(PKGS) $(NET_PKGS))
fuzz-objs: $(LIB) $(SRV_LIB_OBJ)
fuzz: all
	$(MAKE) BUILD=$(FUZZ_OBJ) CC=$(FUZZ_CC) OPT="-g -O1" SAN="$(FUZZ_SAN) -fsanitize=fuzzer-no-link" fuzz-objs
	@mkdir -p build/fuzz
	@for n in $(FUZZ); do f=tests/fuzz/fuzz_$$n.c; \
	    echo "fuzz $$n: building"; \
	    $(FUZZ_CC) $(FUZZ_FLAGS) -Wno-unknown-pragmas -o build/fuzz/fuzz_$$n $$f \
	        $(patsubst $(BUILD)/%,$(FUZZ_OBJ)/%,$(SRV_LIB_OBJ)) $(FUZZ_OBJ)/lib/libnbtf.a \
	        $(shell pkg-config --libs $(PKGS) $(NET_PKGS)) -lm -lpthread || exit 1; \
	    rm -rf build/fuzz/corpus-$$n && mkdir -p build/fuzz/corpus-$$n && cp tests/fuzz/corpus/$$n/* build/fuzz/corpus-$$n/; \
	    $(BUILD)/tests/test_fuzz_$$n --seeds build/fuzz/corpus-$$n || exit 1; \
	    echo "fuzz $$n: $(FUZZ_SECONDS) s"; \
	    OMP_WAIT_POLICY=passive nice -n 15 build/fuzz/fuzz_$$n -max_total_time=$(FUZZ_SECONDS) -max_len=200000 \
	        -timeout=20 -rss_limit_mb=3000 -print_final_stats=1 \
	        -artifact_prefix=build/fuzz/$$n- build/fuzz/corpus-$$n 2>build/fuzz/$$n.log || \
	        { tail -n 40 build/fuzz/$$n.log; exit 1; }; \
	    grep -E '^(#[0-9]+.*DONE|stat::number_of_executed_units|stat::average_exec_per_sec)' build/fuzz/$$n.log; done

# The LD_PRELOAD shim of the I/O fault loops (tests/http/faultio.c); built
# without the sanitizer, it only forwards to the real calls.
$(BUILD)/tests/faultio.so: tests/http/faultio.c
	@mkdir -p $(dir $@)
	$(CC) -O1 -g -fPIC -shared -o $@ $< -ldl -lpthread
$(BUILD)/tests/test_store_faults: $(BUILD)/tests/faultio.so

test: all
	BUILD=$(BUILD) SAN="$(SAN)" sh tests/run.sh

bench: all
	sh tests/bench/run.sh $(NBTF)

# Deliberate bugs, each of which some test must catch (tests/mutate.sh; a
# scratch copy under /tmp, tens of minutes; not part of test or CI).
mutate:
	sh tests/mutate.sh

# Regenerates the corpus and retrains the shipped decoders (hours; resumable).
models: all
	sh models/make_models.sh

# the speed/accuracy study: models/STUDY.md and models/study-*.png
# (models/study.sh; FULL=1 for the whole grid)
study: all
	FULL=$(FULL) sh models/study.sh

asan:
	$(MAKE) BUILD=build/asan OPT=-O1 SAN="-fsanitize=address -fno-omit-frame-pointer" test

ubsan:
	$(MAKE) BUILD=build/ubsan OPT=-O1 SAN="-fsanitize=undefined -fno-sanitize-recover=undefined" test

# The public headers: nbtf.h and every header it includes (the list follows
# nbtf.h, so a new include is installed without editing this file).
PUB_HDR   := core/nbtf.h $(addprefix core/,$(shell sed -n 's/^\#include "\([a-z_]*\.h\)"/\1/p' core/nbtf.h))
# What nbtfd and nbtf load at run time: the trained decoders, their H-plane
# initialisations and the demo materials (not models/checkpoints).
MODEL_FILES := $(wildcard models/*.nbd models/*-hplanes.nbh models/demo*.nbtf)
# The pages nbtfd serves (GET /view, /jobs, /web/FILE): found next to the
# installed binary under share/nbtf/web.
WEB_FILES := $(wildcard server/web/*.html server/web/*.js server/web/*.css)
DOC_FILES := README.md $(wildcard docs/*.md) proto/PROTOCOL.md proto/FORMATS.md proto/UBO.md \
             proto/errors.def deploy/nbtfd.conf deploy/nbtfd.service $(wildcard models/CARD*.md) \
             models/ACCURACY.md models/HIGHLIGHT.md models/FILTER.md
SHARE     := $(DESTDIR)$(PREFIX)/share

install: all
	install -d $(DESTDIR)$(PREFIX)/bin $(DESTDIR)$(PREFIX)/lib $(DESTDIR)$(PREFIX)/include/nbtf
	install -m 755 $(NBTF) $(DESTDIR)$(PREFIX)/bin/nbtf
	$(if $(NBTFD),install -m 755 $(NBTFD) $(DESTDIR)$(PREFIX)/bin/nbtfd)
	install -m 644 $(LIB) $(DESTDIR)$(PREFIX)/lib/libnbtf.a
	install -m 644 $(PUB_HDR) $(DESTDIR)$(PREFIX)/include/nbtf/
	install -d $(DESTDIR)$(PREFIX)/include/proto
	install -d $(DESTDIR)$(PREFIX)/lib/pkgconfig
	install -m 644 $(CLIB) $(DESTDIR)$(PREFIX)/lib/libnbtfclient.a
	install -m 755 $(CLIB_SO) $(DESTDIR)$(PREFIX)/lib/
	ln -sf $(notdir $(CLIB_SO)) $(DESTDIR)$(PREFIX)/lib/$(CLIB_SONAME)
	ln -sf $(CLIB_SONAME) $(DESTDIR)$(PREFIX)/lib/libnbtfclient.so
	install -m 644 client/lib/nbtfc.h $(DESTDIR)$(PREFIX)/include/nbtf/
	sed 's|@PREFIX@|$(PREFIX)|' client/lib/nbtfclient.pc.in > $(DESTDIR)$(PREFIX)/lib/pkgconfig/nbtfclient.pc
	sed 's|@PREFIX@|$(PREFIX)|' core/nbtf.pc.in > $(DESTDIR)$(PREFIX)/lib/pkgconfig/nbtf.pc
	install -m 644 proto/errors.def $(DESTDIR)$(PREFIX)/include/proto/
	install -d $(SHARE)/nbtf/models $(SHARE)/doc/nbtf
	install -m 644 $(MODEL_FILES) $(SHARE)/nbtf/models/
	install -d $(SHARE)/nbtf/web
	install -m 644 $(WEB_FILES) $(SHARE)/nbtf/web/
	install -m 644 $(DOC_FILES) $(SHARE)/doc/nbtf/

clean:
	rm -rf build bin lib

-include $(shell find build -name '*.d' 2>/dev/null)
