"""Formation analysis: the paper's configuration cases (section 2.3) and a scenario's plan check.

cases.py computes (pure, no I/O); figures.py draws; report.py writes the directory.
"""
