"""Everything chmpc writes: the paper reproduction, the report, figures and result files.

* :mod:`~chmpc.reports.reproduce` -- ``chmpc reproduce`` (tables, figures, ``report.md``);
* :mod:`~chmpc.reports.report` -- the Markdown report;
* :mod:`~chmpc.reports.figures`, :mod:`~chmpc.reports.map_figures` -- Matplotlib figures;
* :mod:`~chmpc.reports.comparison`, :mod:`~chmpc.reports.files` -- result files;
* :mod:`~chmpc.reports.plotting`, :mod:`~chmpc.reports.frames` -- what the results' ``plot()``
  and ``to_pandas()`` return (figures; tidy pandas DataFrames, pandas optional).

With the CLI (and the sweep store) this is the only wing that draws figures or writes files.
Its modules are not imported here, so that importing one does not load Matplotlib for all.
"""
