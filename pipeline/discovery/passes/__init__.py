"""The engine's passes, in the order :func:`pipeline.discovery.engine.discover` runs them:

1. :mod:`.search`: forward selection, step by step, until nothing earns its place;
2. :mod:`.eliminate`: backward elimination;
3. :mod:`.confusable`: each accepted effect against its confusable counterpart;
4. :mod:`.debiasing`: the damping debiased, a lag gone to none taken out;
5. :mod:`.resistance`: a resistance's kind;
6. :mod:`.checks`: constants constant, effects followed, partial fits;
7. :mod:`.floor`: the noise floor and lines, what "explained" is judged on;
8. :mod:`.limits`: what an explained recording could not have shown.

The profiles of the gain and the inertia (:mod:`pipeline.discovery.profiles`) and the
words (:mod:`pipeline.discovery.describe`) follow.  No pass names an effect: each asks
the registry what an effect is (:mod:`pipeline.discovery.effects`).
"""
