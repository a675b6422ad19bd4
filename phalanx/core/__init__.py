"""Pure numeric core of Phalanx: graphs, shapes, rigidity, the control law, motion parameters
and estimator assignment.

Conventions, stated once for the whole core:

- Robots are indexed ``0..n-1`` here; scenario files, keys and messages use ids ``1..n``
  (``id = index + 1``). Conversion happens at the boundary, never inside the core.
- ``edges`` is an int array ``(m, 2)`` of robot indices, row ``k`` = edge ``(tail, head)``.
- ``positions`` is a float array ``(n, 2)`` [m; any one fixed frame].
- Everything is numpy in, numpy out. No I/O, no clocks, no logging, no transport.
"""
