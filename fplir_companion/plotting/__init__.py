"""Figures of flights: the ``compare --out`` overview and corner zooms, the ``plot`` of a recording.

``geometry`` (along-track distance, densifying, ENU, corners, zoom limits), ``style`` (colours,
widths and drawing order of every line, ticks, the figure legend, pyplot on Agg), ``panels`` (the
3-D, plan, profile and error-against-time views) and ``figures`` (whole figures and the run
adapters). matplotlib is the optional ``plot`` extra: only ``style.pyplot`` and the drawing
functions import it, when called, so the commands that import this package still start without
it. The service on the robot never imports this package (a contract in pyproject.toml).
"""
