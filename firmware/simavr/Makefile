# The firmware-in-the-loop harness: make -C firmware/simavr  (needs simavr's libsimavr-dev and
# libelf-dev). graspilc builds it on demand (graspilc.hands.simavr.build_harness).
OBJDIR ?= build
CFLAGS ?= -O2
override CFLAGS += -std=gnu11 -Wall -Wextra -Werror $(shell pkg-config --cflags simavr)
LDLIBS = -lsimavr -lelf

$(OBJDIR)/graspilc-simavr: graspilc_simavr.c
	@mkdir -p $(OBJDIR)
	$(CC) $(CFLAGS) -o $@ $< $(LDLIBS)

clean:
	rm -rf $(OBJDIR)

.PHONY: clean
