"""Results files and what reads them: :mod:`.results` (``results.nc`` build, save, load;
``boundaries.csv``; comparing two runs), :mod:`.plots` (the paper's figures, from results files only) and
:mod:`.findings` (the paper's three findings per walker). Never simulates.
"""
