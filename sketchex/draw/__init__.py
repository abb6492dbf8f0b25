"""Drawing strokes over a view: the picture to draw over (:mod:`.picture`), a session that
makes examples from strokes and saves them into the experiment (:mod:`.session`), and the
local web page and its server (:mod:`.server`)."""
