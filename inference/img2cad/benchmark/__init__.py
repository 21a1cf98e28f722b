"""`img2cad evaluate`: the benchmark of the whole system against baselines and ablations, in the
paper's tables (see docs/results/README.md for the definitions of every number).

scoring    one predicted program against one ground-truth object (CD, Seg, #SCC, SymChamfer)
baselines  nearest-neighbour retrieval and the per-category mean template
methods    the rows of the tables and how each one predicts a program
run        every row on every test object (optionally over worker processes)
summary    per-category and mean statistics of the per-object scores
report     results.json and README.md; figures: the qualitative grid and CD histograms
commands   the command line
"""
