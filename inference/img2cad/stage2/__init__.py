"""Stage 2, the TrAssembler: every continuous attribute of a program from an image and its
discrete structure, by Gaussian-mixture flow matching with symmetry guidance.

encoding (program <-> rows, masks, standardisation), model (the network), encoders (image
encoders), flow (GM transition loss, GM-ODE sampler), guidance (signed distance, symmetry
losses), repair (legal loops), assembler (the interface: Assembler.sample, load_assembler),
weights (weight files), examples (data -> batches), train, evaluate, commands (CLI).
"""

# The sampler's default starting-noise scale (flow.sample); here so that command lines can show
# it without importing torch.
TEMPERATURE = 1.0
