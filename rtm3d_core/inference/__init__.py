"""From an image to boxes: decoding (``decode``), the far-field second look, exposure normalisation and
the image-quality monitor, network runners (``backends``), the Detector, the node's settings table and
the one way to build the pipeline (``pipeline``), and the pictures (``visualize``). Imports ``core``,
``model``, ``solver`` and ``deploy``; never ``training`` or ``synth``."""
