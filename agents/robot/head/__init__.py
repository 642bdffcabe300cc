"""The robot's head: two ears on a rigid sphere that pans, and what it hears (issue 23, seeds 000 and 001).

``sphere`` is the head's acoustic model (an interface module: the simulator renders ear signals with it);
``gammatone`` the auditory filterbank; ``binaural_bob`` (seed 000) and ``binaural_sig`` (seed 001) the two
binaural localizers (``method: bob | sig``, chosen by ``localize``; ``binaural`` holds their config and
output); ``streams`` the auditory/visual stream formation of seed 001.
Nothing is imported here, so that importing the interface module loads nothing else.
"""
