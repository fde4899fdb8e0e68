"""The handover's contact rule in pymunk: the reference the jitted model is held to.

sims.handover_model decides "a closed hand touching the ball takes it" with its own
inequality; tests/test_handover.py holds every such decision to what pymunk's
collision engine says here, on random states and on discs that exactly touch.

The world is seen from above (x, y); heights are discrete layers (the hand lattice's
height levels). pymunk holds one prebuilt `Space`, built once per simulator, with
three kinematic bodies: the ball (radius `BALL_RADIUS`) and the two robot hands
(radius `HAND_RADIUS`). Every call *restores* the space from the state: it sets each
body's position, sets each shape's collision filter, and reindexes the shapes, so
nothing of an earlier call survives into this one. Then `Space.shape_query(ball)`
lists the hand shapes that overlap the ball.

The filters carry the rules: a shape in height layer h has category bit 1 << h, so
the ball and a hand can only touch in the same layer, and an *open* hand has mask 0,
so it touches nothing. `shape_query` therefore returns exactly the closed hands that
touch the ball: "a closed hand touching it takes it".

Why a query and no `Space.step`: the ball has no free motion in this task. It is
carried rigidly by its holder, the human's hand or a robot hand, so its pose at every
step is its holder's grip point (a state function). Integrating would only reproduce
that, and a stepped space keeps contact caches (arbiters, warm-start impulses)
between calls, so its result would depend on which states were stepped before: that
breaks branching a search from any state. `shape_query` is stateless.
"""

from __future__ import annotations

import pymunk

from sims.handover import BALL_RADIUS, HAND_RADIUS

#: the index of each hand in `closed_touching`'s arguments and results
RIGHT, LEFT = 0, 1


class BallContact:
    """The cached pymunk space: the ball and the two hands (module docstring)."""

    def __init__(self) -> None:
        self.space = pymunk.Space()
        self.ball = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.ball_shape = pymunk.Circle(self.ball, BALL_RADIUS)
        self.hands = [pymunk.Body(body_type=pymunk.Body.KINEMATIC) for _ in range(2)]
        self.hand_shapes = [pymunk.Circle(h, HAND_RADIUS) for h in self.hands]
        self.space.add(self.ball, self.ball_shape)
        for h, s in zip(self.hands, self.hand_shapes, strict=True):
            self.space.add(h, s)
        self._current: list[tuple[int, bool] | None] = [None, None, None]  # see _set_filter

    def _set_filter(self, i: int, shape: pymunk.Shape, layer: int, active: bool) -> None:
        """Give shape i (0 right hand, 1 left hand, 2 ball) the filter of height `layer`,
        mask 0 unless `active`. The pymunk setter is skipped when the filter is already
        that one, which leaves the same space as setting it again."""
        if self._current[i] != (layer, active):
            bit = 1 << layer
            shape.filter = pymunk.ShapeFilter(categories=bit, mask=bit if active else 0)
            self._current[i] = (layer, active)

    def closed_touching(self, ball_xy, ball_layer: int, hands_xy, hand_layers,
                        closed) -> tuple[bool, bool]:
        """Restore the space and return (right touches, left touches) for the closed
        hands that overlap the ball in the ball's layer.

        ball_xy (x, y); hands_xy ((x, y), (x, y)), hand_layers (h_r, h_l) and
        closed (bool, bool) in the order RIGHT, LEFT.
        """
        self.ball.position = ball_xy
        self._set_filter(2, self.ball_shape, ball_layer, True)
        self.space.reindex_shapes_for_body(self.ball)
        for i, (body, xy, layer, c) in enumerate(zip(self.hands, hands_xy, hand_layers, closed,
                                                     strict=True)):
            body.position = xy
            self._set_filter(i, self.hand_shapes[i], layer, c)
            self.space.reindex_shapes_for_body(body)
        hits = [q.shape for q in self.space.shape_query(self.ball_shape)]
        return (self.hand_shapes[RIGHT] in hits, self.hand_shapes[LEFT] in hits)
