"""Planning before flight, pure (arrays in, values out): the flight prediction of ``mavguide check``
(:mod:`mavguide.planning.predict`) and detour waypoints around obstacles (:mod:`mavguide.planning.detour`)."""
