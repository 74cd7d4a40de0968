# libavanim: build, test, bench. `make help` lists the targets.
SHELL := /bin/bash
.DEFAULT_GOAL := all

CC      ?= cc
PYTHON  ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
BUILD   := build

WARN    := -std=c99 -Wall -Wextra -Wpedantic -Werror -Wshadow -Wstrict-prototypes \
           -Wmissing-prototypes -Wcast-align -Wconversion -Wno-sign-conversion
INC     := -Ilibavanim/include -Ilibavanim/src
CFLAGS_REL := $(WARN) $(INC) -O2 -fstack-usage
CFLAGS_SAN := $(WARN) $(INC) -O1 -g -fno-omit-frame-pointer \
              -fsanitize=address,undefined -fno-sanitize-recover=all

CORE_SRC := $(sort $(wildcard libavanim/src/*.c))
CORE_HDR := libavanim/include/avanim.h $(wildcard libavanim/src/*.h)
REL_OBJ  := $(patsubst libavanim/src/%.c,$(BUILD)/rel/%.o,$(CORE_SRC))
SAN_OBJ  := $(patsubst libavanim/src/%.c,$(BUILD)/san/%.o,$(CORE_SRC))

TOOL_SRC := $(wildcard libavanim/tools/*.c)
TOOLS    := $(patsubst libavanim/tools/%.c,$(BUILD)/%,$(TOOL_SRC))
CTEST_SRC := $(wildcard tests/c/test_*.c)
CTESTS   := $(patsubst tests/c/%.c,$(BUILD)/san/%,$(CTEST_SRC))
CHELP_SRC := $(filter-out $(CTEST_SRC),$(wildcard tests/c/*.c))
CHELPERS := $(patsubst tests/c/%.c,$(BUILD)/san/%,$(CHELP_SRC))
FUZZ_SECONDS ?= 60

.PHONY: all lib tools test test-c test-py fuzz bench venv clean help stack setup setup-demo

all: lib tools                               ## the core (static library) and its tools

lib: $(BUILD)/libavanim.a
tools: $(TOOLS)

$(BUILD)/rel/%.o: libavanim/src/%.c $(CORE_HDR)
	@mkdir -p $(@D)
	$(CC) $(CFLAGS_REL) -c $< -o $@

$(BUILD)/san/%.o: libavanim/src/%.c $(CORE_HDR)
	@mkdir -p $(@D)
	$(CC) $(CFLAGS_SAN) -c $< -o $@

$(BUILD)/libavanim.a: $(REL_OBJ)
	ar rcs $@ $^

$(BUILD)/libavanim_san.a: $(SAN_OBJ)
	ar rcs $@ $^

$(BUILD)/%: libavanim/tools/%.c $(BUILD)/libavanim.a $(wildcard libavanim/tools/*.h)
	$(CC) $(CFLAGS_REL) $< $(BUILD)/libavanim.a -lm -o $@

$(BUILD)/san/%: tests/c/%.c $(BUILD)/libavanim_san.a $(wildcard tests/c/*.h)
	$(CC) $(CFLAGS_SAN) -Itests/c $< $(BUILD)/libavanim_san.a -lm -o $@

$(BUILD)/san/tools/%: libavanim/tools/%.c $(BUILD)/libavanim_san.a $(wildcard libavanim/tools/*.h)
	@mkdir -p $(@D)
	$(CC) $(CFLAGS_SAN) $< $(BUILD)/libavanim_san.a -lm -o $@

# ---------------------------------------------------------------- setup
setup:                                       ## Debian packages (apt-get) the tests and demos need
	@.ci/install-debs.sh .ci/debian-packages.txt

setup-demo:                                  ## only the Debian packages make demo needs
	@.ci/install-debs.sh .ci/debian-packages-demo.txt

# ---------------------------------------------------------------- venv
$(VENV)/.base: | setup-demo
	@echo "setup: creating the virtual environment $(VENV)"
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	touch $@

$(VENV)/.stamp: requirements.txt training/requirements.txt $(VENV)/.base | setup
	@echo "setup: installing the Python packages of the tests and the training into $(VENV) (torch: minutes)"
	$(VPY) -m pip install -q -r requirements.txt -r training/requirements.txt
	touch $@

venv: $(VENV)/.stamp                         ## Python environment for tests and tools

# ---------------------------------------------------------------- tests
test-c: $(CTESTS) $(CHELPERS) $(patsubst libavanim/tools/%.c,$(BUILD)/san/tools/%,$(TOOL_SRC)) lib
	@set -e; for t in $(CTESTS); do echo "== $$t"; $$t; done
	tests/check_symbols.sh $(REL_OBJ)

test-py: venv all $(CHELPERS) $(patsubst libavanim/tools/%.c,$(BUILD)/san/tools/%,$(TOOL_SRC))
	PYTHONPATH=training $(VPY) -m pytest -q tests/python

fuzz: $(BUILD)/fuzz/fuzz_model $(BUILD)/san/make_seed  ## bounded libFuzzer run of the model parser
	@mkdir -p $(BUILD)/fuzz/seeds
	$(BUILD)/san/make_seed $(BUILD)/fuzz/seeds
	$(call fuzz_run,$(BUILD)/fuzz/fuzz_model,fuzz_model,$(FUZZ_SECONDS),$(BUILD)/fuzz/seeds)

$(BUILD)/fuzz/fuzz_model: tests/fuzz/fuzz_model.c $(CORE_SRC) $(CORE_HDR)
	@mkdir -p $(@D)
	clang $(WARN) $(INC) -O1 -g -fsanitize=fuzzer,address,undefined \
	    -fno-sanitize-recover=all tests/fuzz/fuzz_model.c $(CORE_SRC) -lm -o $@

# A bounded libFuzzer run: $(call fuzz_run,BINARY,NAME,SECONDS,SEED_DIR) runs
# BINARY for SECONDS over build/fuzz/NAME_corpus and SEED_DIR, keeps its log
# in build/fuzz/NAME_log.txt (printed on failure) and prints the summary line.
define fuzz_run
	@mkdir -p $(BUILD)/fuzz/$(2)_corpus
	$(1) -max_total_time=$(3) -rss_limit_mb=2048 -artifact_prefix=$(BUILD)/fuzz/$(2)_ \
	    -print_final_stats=1 $(BUILD)/fuzz/$(2)_corpus $(4) > $(BUILD)/fuzz/$(2)_log.txt 2>&1 \
	    || { tail -n 40 $(BUILD)/fuzz/$(2)_log.txt; exit 1; }
	@grep -E 'stat::number_of_executed_units|Done' $(BUILD)/fuzz/$(2)_log.txt | tr '\n' ' '; echo
	@echo "$(2): 1 passed, 0 failed"
endef

# Feature areas add their own targets in mk/*.mk and append to TEST_EXTRA,
# FUZZ_TARGETS and BENCH_EXTRA.
TEST_EXTRA :=
BENCH_EXTRA :=
-include $(sort $(wildcard mk/*.mk))

test: setup test-c stack fuzz test-py $(TEST_EXTRA) ## every test: C (ASan+UBSan), stack bound, fuzz, Python

bench: python-install all $(BENCH_EXTRA)             ## speed, size and the onnxruntime peer
	PYTHONPATH=training $(VPY) -m avanim_train.eval.bench

stack: $(CORE_SRC) $(CORE_HDR)                ## worst-case stack depth per public call (-O2)
	@mkdir -p $(BUILD)/stack
	@for f in $(CORE_SRC); do $(CC) $(CFLAGS_REL) -fcallgraph-info=su -c $$f \
	    -o $(BUILD)/stack/$$(basename $$f .c).o -dumpdir $(BUILD)/stack/ || exit 1; done
	@$(PYTHON) libavanim/tools/stack_depth.py $(BUILD)/stack/*.ci

clean:
	rm -rf $(BUILD)

help:
	@grep -hE '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed 's/:.*## /\t/'
