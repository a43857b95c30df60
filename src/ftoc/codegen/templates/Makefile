# Builds the controller of scenario "@SCENARIO@" (written by `ftoc codegen`).
#   make            the example loop ./ftoc_example and the libraries
#   make run        1000 periods against the stub plant
# The controller keeps ftoc's rounding (its verification) with -ffp-contract=off and without
# -ffast-math; CFLAGS (default -O2) is yours.
CC ?= cc
CFLAGS ?= -O2
FTOC_CFLAGS = -std=c99 -Wall -Wextra -Wpedantic -Werror -ffp-contract=off
LDLIBS = -lm

all: ftoc_example libftoc_controller.a libftoc_controller.so

ftoc_controller.o: ftoc_controller.c ftoc_controller.h
	$(CC) $(FTOC_CFLAGS) $(CFLAGS) -fPIC -c -o $@ ftoc_controller.c

libftoc_controller.a: ftoc_controller.o
	$(AR) rcs $@ ftoc_controller.o

libftoc_controller.so: ftoc_controller.o
	$(CC) -shared -o $@ ftoc_controller.o $(LDLIBS)

ftoc_example: example_main.c ftoc_controller.o ftoc_controller.h
	$(CC) $(FTOC_CFLAGS) $(CFLAGS) -o $@ example_main.c ftoc_controller.o $(LDLIBS)

run: ftoc_example
	./ftoc_example --periods 1000

clean:
	rm -f ftoc_controller.o libftoc_controller.a libftoc_controller.so ftoc_example

.PHONY: all run clean
