# client/examples -- programs that use libnbtfclient as an installed
# library: nothing from the source tree, only what `make install` put under
# PREFIX, found through pkg-config.
#
#   make install PREFIX=$HOME/nbtf                      (at the top of the tree)
#   PKG_CONFIG_PATH=$HOME/nbtf/lib/pkgconfig make -C client/examples
#   make -C client/examples STATIC=1                    (link libnbtfclient.a)
CC      ?= cc
CFLAGS  ?= -O2 -g -Wall -Wextra
PKG     := nbtfclient
ifeq ($(STATIC),1)
# the client statically, what it requires (libcurl, jansson) as shared
# libraries: pkg-config --static lists exactly those (nbtfclient.pc)
LIBS    := $(shell pkg-config --variable=libdir $(PKG))/libnbtfclient.a \
           $(filter-out -lnbtfclient,$(shell pkg-config --static --libs $(PKG)))
else
# the rpath lets the programs run from a private PREFIX without LD_LIBRARY_PATH
LIBS    := $(shell pkg-config --libs $(PKG)) -Wl,-rpath,$(shell pkg-config --variable=libdir $(PKG))
endif
CFLAGS  += $(shell pkg-config --cflags $(PKG))
PROGS   := hello_eval remote_render

all: $(PROGS)

%: %.c
	$(CC) $(CFLAGS) -o $@ $< $(LIBS) -lm

clean:
	rm -f $(PROGS)

.PHONY: all clean
