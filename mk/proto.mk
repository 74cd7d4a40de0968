# Wire protocols (libavanim/src/proto*.c, docs/protocol.md), the simulated
# controller firmware (firmware_sim/) and their tests.
#
#   make firmware        build/fw/servo_board, build/fw/led_mask
#   make test-firmware   the firmware end to end through real pseudo-terminals
#   make fuzz-proto      bounded libFuzzer run: native decoder, map, firmware logic
#
# The C tests tests/c/test_proto*.c run in `make test-c` like every other;
# tests/c/test_firmware*.c link the firmware logic too (rule below).

FW_DIR   := firmware_sim
FW_LOGIC := $(FW_DIR)/fw_link.c $(FW_DIR)/hobby_rx.c $(FW_DIR)/servo_board.c $(FW_DIR)/led_mask.c
FW_HDR   := $(wildcard $(FW_DIR)/*.h)
FW_PROGS := servo_board led_mask
FW_TESTS := $(patsubst tests/c/%.c,$(BUILD)/san/%,$(wildcard tests/c/test_firmware*.c))
FUZZ_PROTO_SECONDS ?= 30

.PHONY: firmware test-firmware fuzz-proto

# firmware logic tests: the test, the logic, the sanitized core
$(FW_TESTS): $(BUILD)/san/%: tests/c/%.c $(FW_LOGIC) $(FW_HDR) $(BUILD)/libavanim_san.a $(wildcard tests/c/*.h)
	$(CC) $(CFLAGS_SAN) -Itests/c -I$(FW_DIR) $< $(FW_LOGIC) $(BUILD)/libavanim_san.a -lm -o $@

firmware: $(addprefix $(BUILD)/fw/,$(FW_PROGS))  ## the simulated servo board and LED mask

$(BUILD)/fw/%: $(FW_DIR)/%_main.c $(FW_DIR)/host.c $(FW_LOGIC) $(FW_HDR) $(BUILD)/libavanim.a
	@mkdir -p $(@D)
	$(CC) $(WARN) $(INC) -O2 -I$(FW_DIR) $< $(FW_DIR)/host.c $(FW_LOGIC) $(BUILD)/libavanim.a -lm -o $@

$(BUILD)/san/fw/%: $(FW_DIR)/%_main.c $(FW_DIR)/host.c $(FW_LOGIC) $(FW_HDR) $(BUILD)/libavanim_san.a
	@mkdir -p $(@D)
	$(CC) $(CFLAGS_SAN) -I$(FW_DIR) $< $(FW_DIR)/host.c $(FW_LOGIC) $(BUILD)/libavanim_san.a -lm -o $@

$(BUILD)/san/fw/pty_host: tests/firmware/pty_host.c $(FW_DIR)/host.c $(FW_HDR) $(BUILD)/libavanim_san.a
	@mkdir -p $(@D)
	$(CC) $(CFLAGS_SAN) -I$(FW_DIR) $< $(FW_DIR)/host.c $(BUILD)/libavanim_san.a -lm -o $@

test-firmware: $(addprefix $(BUILD)/san/fw/,$(FW_PROGS) pty_host)  ## firmware through real ptys
	tests/firmware/e2e_pty.sh $(BUILD)/san/fw $(BUILD)/e2e

# ---------------------------------------------------------------- fuzz
$(BUILD)/fuzz/fuzz_proto: tests/fuzz/fuzz_proto.c $(CORE_SRC) $(CORE_HDR) $(FW_LOGIC) $(FW_HDR)
	@mkdir -p $(@D)
	clang $(WARN) $(INC) -I$(FW_DIR) -O1 -g -fsanitize=fuzzer,address,undefined \
	    -fno-sanitize-recover=all $< $(CORE_SRC) $(FW_LOGIC) -lm -o $@

$(BUILD)/fuzz/proto_seed: tests/fuzz/proto_seed.c $(BUILD)/libavanim_san.a
	@mkdir -p $(@D)
	$(CC) $(CFLAGS_SAN) $< $(BUILD)/libavanim_san.a -lm -o $@

fuzz-proto: $(BUILD)/fuzz/fuzz_proto $(BUILD)/fuzz/proto_seed  ## bounded libFuzzer run of the protocol decoder and map
	@mkdir -p $(BUILD)/fuzz/proto_seeds
	$(BUILD)/fuzz/proto_seed $(BUILD)/fuzz/proto_seeds
	$(call fuzz_run,$(BUILD)/fuzz/fuzz_proto,fuzz_proto,$(FUZZ_PROTO_SECONDS),$(BUILD)/fuzz/proto_seeds)

TEST_EXTRA += test-firmware fuzz-proto
