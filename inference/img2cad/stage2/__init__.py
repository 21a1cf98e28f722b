"""Stage 2, the TrAssembler: every continuous attribute of a program from an image and its
discrete structure, by Gaussian-mixture flow matching with symmetry guidance."""
