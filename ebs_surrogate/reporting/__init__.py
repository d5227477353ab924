"""Figures and reports: the end-to-end demo, its Markdown report, plots and the paper study.

* :mod:`.demo` — ``ebs-surrogate demo`` (generate, train, export, closed loop, fidelity);
* :mod:`.report` — the demo's Markdown report;
* :mod:`.plots`, :mod:`.envelope_plots`, :mod:`.paper_plots` — matplotlib figures;
* :mod:`.paper_study` — the paper-style model study the demo reports.
"""
