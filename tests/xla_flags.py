"""The XLA flags the suite compiles with (tests/conftest.py sets them before jax starts).

Most of the suite's time on two cores is XLA compiling small programs that then run for
milliseconds: LLVM's optimisation passes cost more than they save here (the suite ran 11:10
cold with them, the tiny models' training 70 s against 41 s). HLO-level rewrites still run,
so the programs compute what they compute in use. XLA's newer fusion emitters (MLIR) take
about twice as long to compile as its classic elemental emitters (2026-12-24: the at-start
STL test's 13 programs 15.5 s against 7.1 s; bench/notes/2026-12-24-suite-compile-flags.md),
so the suite uses the classic ones. The CLI keeps XLA's defaults: at run time the two
emitters are equally fast.
"""

SUITE_XLA_FLAGS = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")
