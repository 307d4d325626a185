"""The workflows a user calls, from Python or through the commands: :func:`~.analyze.analyze` and
:func:`~.analyze.sweep`, :func:`~.check.check`, :func:`~.tune.tune`, :func:`~.schedule.schedule` and
:func:`~.simulate.simulate`, each returning a frozen result object (:class:`shfes_opt.output.result.Result`).
Re-exported by :mod:`shfes_opt`.

Each runs with BLAS pinned to one thread (:func:`shfes_opt.numerics.parallel.single_blas_thread`), as the
commands do: faster on these small dense kernels, and the same rounding, so that a call and its command give the
same numbers."""
