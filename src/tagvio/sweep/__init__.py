"""Sweeps: many recordings x settings x seeds in one command, on Ray, with one table and one report.

- :mod:`tagvio.sweep.spec`: the sweep file, every cell's run configuration checked before anything runs;
- :mod:`tagvio.sweep.cell`: one cell on a worker (``tagvio run``, then the evaluation and report);
- :mod:`tagvio.sweep.execute`: the driver on Ray (local or ``--address``), ``--resume``, Ctrl-C;
- :mod:`tagvio.sweep.results` / :mod:`tagvio.sweep.report`: ``results.csv``/``.json``, ``report.html``.

Ray is imported only by :func:`tagvio.sweep.execute.run_sweep` (the optional ``cluster`` extra).
"""
