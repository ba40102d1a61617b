"""Stage 1 of the frame path: marker detection in a fluoroscopy frame.

Owns the frame normalisation, the onnxruntime Focal U-Net and the classical detector, and
the sub-pixel marker centres they return (:class:`Detections`).

May import: ``geometry``, ``io``, ``errors``, numpy, OpenCV, onnxruntime. Never imports
``classify``, ``pose``, ``shape``, ROS or torch.
"""
