"""The workflows a user calls, from Python or through the commands: :func:`~.analyze.analyze` and
:func:`~.analyze.sweep`, :func:`~.check.check`, :func:`~.tune.tune`, :func:`~.schedule.schedule` and
:func:`~.simulate.simulate`, each returning a frozen result object (:class:`shfes_opt.output.result.Result`).
Re-exported by :mod:`shfes_opt`."""
