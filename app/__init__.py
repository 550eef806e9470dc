"""Entry points: the ``ges-drs`` command line (and, with later work, the dashboard and the trainer)."""
