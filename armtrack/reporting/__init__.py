"""Reports of a comparison: Markdown/CSV tables (:mod:`.tables`) and figures (:mod:`.figures`).

Both take the plain data a comparison produced (the ``report.json`` dict, or a
:class:`armtrack.compare.CompareResult` for the figures' time series) and return text or
write one file atomically; matplotlib is imported only when a figure is drawn.
"""
