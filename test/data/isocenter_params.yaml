# test/nodes/test_graph.py: the graph publishing poses in the isocenter frame.
/**:
  ros__parameters:
    design_file: fenestrated
    carm_file: flat_panel_512

/**/segment_pose:
  ros__parameters:
    output_frame: carm_isocenter

/**/graft_mesh:
  ros__parameters:
    mesh_period_s: 0.0
