"""The compiled kernel: the one implementation of the monitored MRAC's math.

* :mod:`.law` -- adaptive laws and projection (section 4);
* :mod:`.monitors` -- drift monitors and the composite score (section 5);
* :mod:`.controller` -- one controller step with the supervisor (sections 6-7);
* :mod:`.plant` -- the simulated true plant;
* :mod:`.loops` -- compiled loops: simulation into the ring, replay, external step;
* :mod:`.forced` -- replay with the recorded estimate injected (seed CSV logs);
* :mod:`.sweep` -- the threshold sweep's compiled blocks and their layouts (the host side
  that drives them is :mod:`replay.shared_sweep`);
* :mod:`.layout` -- the parameter/state layouts and their construction from a Config.
"""
