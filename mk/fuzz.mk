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
	@mkdir -p $(BUILD)/fuzz/values_seeds
	@for k in 0 1 2 3 4 5; do printf "\\x0$$k" > $(BUILD)/fuzz/values_seeds/base_$$k; done
	$(call fuzz_run,$(BUILD)/fuzz/fuzz_model_values,fuzz_model_values,$(FUZZ_VALUES_SECONDS),$(BUILD)/fuzz/values_seeds)

fuzz: fuzz-values
