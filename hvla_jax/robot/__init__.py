"""The Unitree G1 embodiment: model (``g1``), forward kinematics (``kinematics``) and the
retargeting of 15-joint human motion to G1 joint angles (``retarget``)."""
