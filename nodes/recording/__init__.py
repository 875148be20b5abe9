"""Sessions in rerun: the raw messages of a session in an ``.rrd`` (:mod:`.archive`),
their decoded views (:mod:`.views`), the viewer layout (:mod:`.blueprint`), the
recorder's pipeline that ties them together (:mod:`.session`), and playing a session
back (:mod:`.playback`)."""
