"""The circle of a G2/G3 block (being written)."""
