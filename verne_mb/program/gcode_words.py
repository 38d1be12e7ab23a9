"""One line of G-code into its words (being written)."""
