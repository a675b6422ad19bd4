"""A model of the network between the processes: delay, loss, bursts, duplicates, reordering.

:mod:`phalanx.scenario.network` is the scenario's ``[network]`` section; :mod:`phalanx.network.model`
the transport decorator that applies it, the same in ``phalanx sim`` and under ``phalanx up``.
"""
