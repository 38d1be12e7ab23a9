"""The paper's geometric method (``method``) and its figures (``plots``).

It reads the model file only and imports nothing of the multibody side: it is the
independent witness the comparison relies on.
"""
