"""Generated, compiled kernels: the body's dynamics generated as C (CasADi's code generator),
built by the system C compiler into libraries cached on disk, and the evaluators that call them
(a numpy path where no compiler is found). The cache key hashes the source of every module the
C is derived from (GENERATOR_SOURCES), so an edit there builds new libraries; the child that
builds and checks each library runs as a script and imports no limb_mpc module.

May import: :mod:`limb_mpc.systems.body` (the body, whose equations it generates).
"""
