import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


@pytest.fixture
def signal_at_first_line():
    """An ``echo`` for a run that sends this process the given signal at the run's first
    line (before its first step: a deterministic place for a run to be asked to stop)."""
    import os

    def make(signum):
        sent = []

        def echo(msg):
            if not sent:
                sent.append(msg)
                os.kill(os.getpid(), signum)
        return echo
    return make
