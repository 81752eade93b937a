"""Vision-conditioned tasks: egocentric scenes of the G1 with task objects (``scenes``), the
eight vision tasks with their instructions, scripted motions and success tests (``tasks``)."""
