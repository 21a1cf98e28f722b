"""The question every VLM backend asks (the paper's task: semantic part comments, then the
command types of each part), and the answer it is trained to give (structure.to_text)."""

from freecad_img2cad import program

TEMPLATE = """This image shows one piece of {what}. Describe its CAD structure in the structure language.
Write one block per part, blocks separated by a blank line. A block starts with a comment
'# <label> <instance>' where the label is one of: {labels}. Then, for each extrusion of the
part: a '<SOL>' line per profile loop, each followed by one line per curve (L line, A arc,
R circle, a circle alone in its loop), then 'E', 'E symmetric' or 'E two_sided'. Write
'<CUT>' before the loops of an extrusion that cuts material away. Start with the lines
'@category <category>' and '@symmetry none|reflection|rotational N'. Answer with the structure only."""


def question(category=None):
    """The prompt for a category, or for any of them when it is None (auto)."""
    if category is None:
        labels = sorted({label for c in program.CATEGORIES for label in program.VOCABULARY[c]})
        what = "furniture (category: %s)" % " or ".join(program.CATEGORIES)
    else:
        labels, what = program.VOCABULARY[category], "furniture of category %s" % category
    return TEMPLATE.format(what=what, labels=", ".join(labels))


def retry_question(question, reason):
    """The question again, saying why the previous answer was refused (a constrained re-ask)."""
    return question + ("\nYour previous answer was not valid (%s). Answer again, following the format exactly."
                       % reason)
