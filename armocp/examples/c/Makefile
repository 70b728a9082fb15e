# Build the standalone example against an export:  make OUT=/path/to/export [CONFIG=va6]
#   armocp export --config va6 --out out/export && make OUT=out/export && ./arm_va6
OUT ?= ../../out/export
CONFIG ?= va6
CC ?= cc
CFLAGS ?= -O2 -Wall

arm_$(CONFIG): main.c $(OUT)/libarmocp_$(CONFIG).so
	$(CC) $(CFLAGS) -I$(OUT) -DARMOCP_EXAMPLE_HEADER='"armocp_$(CONFIG)_example.h"' main.c \
	  -L$(OUT) -larmocp_$(CONFIG) -Wl,-rpath,$(abspath $(OUT)) -lm -o $@

clean:
	rm -f arm_$(CONFIG)
.PHONY: clean
