"""What the ``sandswim`` commands write besides their data: reports, plots, HTML pages.

The application layer under the command line (``sandswim_ros.cli``, argparse plus a call):
``demo`` (the demo's sweep plots, bag checks and ``report.html``), ``mission`` (the demo's
hardware-in-the-loop run and sim-to-real diagnosis, with their report sections), ``page``
(self-contained HTML: data URIs, image and video tags, VP8/WebM, tables), ``sweep``
(``sandswim sweep``'s table and plot), ``calibrate`` (``sandswim calibrate``'s fit files,
presets and plots). Nothing here imports the command line.
"""
