"""Manufacturing tolerances on the multibody model.

The linear study (``linear``), exact corners (``corners``), synthesis (``synthesis``), the Monte Carlo
(``montecarlo``), the study of ``verne-mb tolerance`` (``study``), its figures (``figures``) and the report's
section (``section``).
"""
