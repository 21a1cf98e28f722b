"""Stage 2, the TrAssembler: every continuous attribute of a program from an image and its
discrete structure, by Gaussian-mixture flow matching with symmetry guidance.

encoding (program <-> rows, masks, standardisation), model (the network), encoders (image
encoders), inputs (their input from data and photos), flow (GM transition loss, GM-ODE sampler),
guidance (signed distance, symmetry losses), repair (legal loops), assembler (the interface:
Assembler.sample, load_assembler), weights (weight files), examples (data -> batches), train,
evaluate, commands (CLI).
"""

# The sampler's default starting-noise scale (flow.sample); here so that command lines can show
# it without importing torch. Chosen on val chairs (docs/benchmarks.md): CD 0.2444 at 1, 0.2074
# at 0.5, 0.2025 at 0.25, 0.2008 at 0; 0.25 keeps several candidates of one image distinct.
TEMPERATURE = 0.25

# The model's variants (model.py): the full model, the paper's ablations, and the regression heads
# that start the flat and nosem flow models (train.initial_weights).
VARIANTS = ("full", "flat", "nosem", "regression", "flat-regression", "nosem-regression")

# How a flow head's values are read (model.py): the first is the default for new weights.
OUTPUTS = ("preconditioned", "velocity")
