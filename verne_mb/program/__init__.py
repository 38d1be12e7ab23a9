"""Part programs (issue 23): will this G-code run on this machine, and how accurately?

The dialect parser knows nothing of the machine: ``gcode.parse(lines)`` yields the blocks of a
program with their line numbers, in the program frame. Its modules:

* ``gcode``: the parser and its modal state (lines in, blocks out, streamed);
* ``gcode_words``: one line into its words (case, spaces, comments, numbers);
* ``gcode_blocks``: the blocks and arcs it yields, and its error;
* ``gcode_arcs``: an arc's centre from I/J/K or R, its sweep and end-point check.

The machine's side:

* ``frames``: the setup file and the program frame placed in the machine frame at A, C;
* ``path``: a block's tool-tip path interpolated in the machine frame (step, chord);
* ``check``: the per-point check (controller's strokes, the machine's verdict, speeds);
* ``stock``: the workpiece stock as an obstacle turning with the table;
* ``run``: the program streamed through the check, block records and their summary;
* ``output``: the JSON object (blocks streamed) and ``path.csv``;
* ``page``: ``index.html``, the machine following the path, speeds and error.
"""
