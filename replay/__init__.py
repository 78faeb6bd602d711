"""BVH files played as live streams over the wire, and the ``mocaprec`` command line.

The top of the import graph (``replay -> stream -> engine``): the command
line lives here because it drives all three layers.
"""
