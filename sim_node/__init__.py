"""The simulated robot: planar chain, reference servo model, RFT medium, quasi-static body.

Public API (no ROS imports; ``sim_node.node`` is the ROS adapter)::

    from sim_node.simulate import simulate, Simulator, SimResult
    from sim_node.effects import effect, parse_effects, REGISTRY
    from sim_node.metrics import run_metrics
    from sim_node.runs import wave_commands, run_wave
    from sim_node.theory import smooth_body_eta

    res = simulate(cfg, commands_t, commands, effects=[effect("backlash", width=0.05)])
    m = run_metrics(res, frequency=1.0)          # speed, eta, wavelength, torque amplitudes

See docs/simulation.md.
"""
