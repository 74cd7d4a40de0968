# Corrupt values under a valid CRC (tests/fuzz/fuzz_model_values.c): the
# fuzzer patches the sections of a small valid model, the target recomputes
# the CRC, and whatever still parses runs through the animator, which must
# never hand back a non-finite value. Part of `make fuzz`, bounded like
# fuzz_model.
#
#   make fuzz-values [FUZZ_VALUES_SECONDS=25]

FUZZ_VALUES_SECONDS ?= 25

.PHONY: fuzz-values

$(BUILD)/fuzz/fuzz_model_values: tests/fuzz/fuzz_model_values.c tests/c/avm_build.h tests/c/crc32_ref.h $(CORE_SRC) $(CORE_HDR)
	@mkdir -p $(@D)
	clang $(WARN) $(INC) -O1 -g -fsanitize=fuzzer,address,undefined \
	    -fno-sanitize-recover=all $< $(CORE_SRC) -lm -o $@

fuzz-values: $(BUILD)/fuzz/fuzz_model_values  ## bounded libFuzzer run: corrupt values, valid CRC, animator output finite
	@mkdir -p $(BUILD)/fuzz/values_corpus $(BUILD)/fuzz/values_seeds
	@for k in 0 1 2 3 4 5; do printf "\\x0$$k" > $(BUILD)/fuzz/values_seeds/base_$$k; done
	$(BUILD)/fuzz/fuzz_model_values -max_total_time=$(FUZZ_VALUES_SECONDS) -rss_limit_mb=2048 \
	    -artifact_prefix=$(BUILD)/fuzz/values_ -print_final_stats=1 \
	    $(BUILD)/fuzz/values_corpus $(BUILD)/fuzz/values_seeds > $(BUILD)/fuzz/values_log.txt 2>&1 \
	    || { tail -n 40 $(BUILD)/fuzz/values_log.txt; exit 1; }
	@grep -E 'stat::number_of_executed_units|Done' $(BUILD)/fuzz/values_log.txt | tr '\n' ' '; echo
	@echo "fuzz_model_values: 1 passed, 0 failed"

fuzz: fuzz-values
