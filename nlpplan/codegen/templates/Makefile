# nlpplan embedded planner for scene '@NAME@' (N = @N_POINTS@, K = @N_FREE@).
# `make` builds ./$(PROGRAM) (default: example) with a C compiler and libm only;
# `make run` plans the exported scene. Override e.g. `make CC=clang PROGRAM=plan`.
CC ?= cc
# -ffp-contract=off: no fused multiply-add, so results match the Python planner.
CFLAGS ?= -O2 -ffp-contract=off
LDLIBS = -lm
PROGRAM ?= example
OBJS = example.o nlpplan_planner.o nlpplan_generated.o

$(PROGRAM): $(OBJS)
	$(CC) $(CFLAGS) $(LDFLAGS) -o $@ $(OBJS) $(LDLIBS)

%.o: %.c nlpplan_planner.h nlpplan_generated.h
	$(CC) $(CFLAGS) -c -o $@ $<

run: $(PROGRAM)
	./$(PROGRAM) nlpplan_scene.txt

clean:
	rm -f $(OBJS) $(PROGRAM)

.PHONY: run clean
