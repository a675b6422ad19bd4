"""Reports and figures computed from recordings.

:mod:`phalanx.analysis.report` computes the metrics as data (``compute_report``,
``report_to_json``, ``format_report``); :mod:`phalanx.analysis.figures` only draws
(``write_figures``) and is the only module here that imports matplotlib.
"""
