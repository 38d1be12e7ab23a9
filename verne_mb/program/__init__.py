"""Part programs (issue 23): will this G-code run on this machine, and how accurately?

The dialect parser (``gcode``, with its blocks in ``gcode_blocks``, its lexer in ``gcode_words`` and
its arcs in ``gcode_arcs``) knows nothing of the machine: ``parse(lines)`` yields the blocks of a
program with their line numbers, in the program frame.
"""
