"""Scenario files: TOML decoded into typed Structs, validated, then resolved once.

``phalanx.scenario.load.load_scenario(path_or_name, overrides)`` reads the file (or a packaged
example by name), applies ``--set dotted.key=value`` overrides, decodes with unknown fields
forbidden and every range declared on the schema (``Annotated[..., Meta(...)]``), fills seeded
random defaults, builds the desired shape, checks rigidity and the estimator assignment, and
returns a frozen :class:`~phalanx.scenario.schema.Scenario`. Every problem raises
:class:`phalanx.errors.ScenarioError` naming the field, the value and the fix.

One module per concern; import the one you need (this package's own namespace is empty, so that
a robot importing its config loads nothing else):

- ``base``: the Struct every table derives from, and the small types they share.
- ``limits``: ``[limits]``, how fast the operator may move the shape (the file and every robot hold it).
- ``port``: ``[port]``, where the agents' scans come from and their velocity goes (the world, ROS 2,
  serial devices; the file and every robot hold it).
- ``schema``: every other table of a scenario file as written (``ScenarioFile``) and the resolved
  ``Scenario``, with its JSON form.
- ``agent_config``: ``AgentConfig`` and ``agent_config(scenario, id)``, all a robot may know; the
  only scenario module agent code imports.
- ``validate``: plain data checked against the schema, and where and why it breaks, in words.
- ``parse``: TOML text and ``--set`` overrides to a ``ScenarioFile``.
- ``resolve``: a ``ScenarioFile`` to a ``Scenario`` (seeded defaults, shape, assignment, limits).
- ``examples``: the example scenarios shipped in the package, and what a scenario argument names.
- ``load``: ``load_scenario``, the one call from a file or an example's name to a ``Scenario``.
- ``doc``: the field reference of docs/SCENARIOS.md, generated from the schema.

Units are in the field names (``_m``, ``_s``, ``_deg``, ``_hz``); frames: robot positions are
in the world frame, shape positions in the shape frame (centroid at 0).

Adding a field: give it a type, a default and a ``Meta`` with its range and a one-line
``description`` (``extra={"hint": ...}`` adds advice to its range error, ``extra={"unit": ...}``
names a unit its name does not carry), then regenerate docs/SCENARIOS.md with
``phalanx validate --fields --write-doc docs/SCENARIOS.md``. Rules that tie two fields together go in
:func:`phalanx.scenario.resolve.resolve`, raising ``ScenarioError`` the same way.
"""
