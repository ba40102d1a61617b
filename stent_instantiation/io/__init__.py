"""Files in and out: the JSON contracts of the command line, YAML, images, shipped resources.

Owns reading and writing what crosses the package's boundary as files (DESIGN.md,
"Contracts"), and where the shipped files are (``resources``).

May import: ``errors``, numpy, OpenCV, PyYAML, onnxruntime and the core types it (de)serialises.
Never imports ROS.
"""
