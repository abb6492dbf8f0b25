"""After a method's example: its volume kept (``volume``, ``pipeline.volume``) and one example
from several views' examples (``multiview``, ``[[examples]]``)."""
