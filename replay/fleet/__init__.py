"""Campaigns and fleet audits: section 8 of the seed as one command and one report.

Modules: ``campaign`` (record every scenario x seed, the manifest), ``logs`` (which files a
DIR/GLOB names, content hashes), ``tasks`` (the one task function: log path + config -> rows),
``execute`` (run tasks serially or on Dask distributed, with the results index), ``dataset``
(the Parquet results), ``checklist`` (section 8's checks over the rows), ``report``
(the campaign report, HTML + Markdown), ``command`` (the ``campaign`` and ``fleet`` subcommands).
"""
