"""The ``knee-fmu`` command (``main``) and its study commands (``studies``), with what they share (``common``,
``outdir``) and the Monte Carlo benchmark (``bench_montecarlo``). Thin adapters: no physics here."""
