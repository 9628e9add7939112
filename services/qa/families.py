"""Answers for the families that are about things: which UAVs, when, how many, what colour, how
long, which first, what is near what, what a UAV saw. Each reads instances from an
:class:`~services.qa.instances.ObjectSource` (the whole memory's, not a top-k of frames) and
returns a :class:`~services.qa.reader.ReaderAnswer` with its typed fields and a raw confidence
(:mod:`services.qa.confidence` turns it into the calibrated one and decides ``unknown``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import inflect

from services.qa import confidence as conf
from services.qa.instances import (
    DETECTION_RADIUS_M,
    FRAGMENT_RATIO,
    FRAGMENT_REACH,
    Instance,
    ObjectSource,
    Query,
)
from services.qa.lexicon import Lexicon, default_lexicon
from services.qa.parser import ParsedQuestion, Target
from services.qa.reader import ReaderAnswer, target_grade
from services.qa.spans import uav_matches

NEAR_M = 40.0  # "near", "next to": centres within this (plus both radii)
SECTOR_M = 250.0  # "north of X": how far a compass relation reaches
BETWEEN_M = 25.0  # "between A and B": off the A–B segment by at most this
NEAREST_MARGIN_M = 10.0  # "nearest X": a runner-up this much further leaves no doubt
MIN_COUNT_OBS = 2  # an instance seen once is a likely caption error: not counted
FRAGMENT_MAX_OBS = 12  # "a few sightings": a count checks these for a misnamed fragment


_INFLECT = inflect.engine()  # built at import: its first use costs seconds


def _words(n: int) -> str:
    return _INFLECT.number_to_words(n)  # type: ignore[return-value]


def _plural(noun: str, n: int) -> str:
    return noun if n == 1 else _INFLECT.plural_noun(noun)  # type: ignore[return-value]


def _list(names: list[str]) -> str:
    return _INFLECT.join(names) if names else "nothing"  # type: ignore[return-value]


def _rel_words(rel: str | None) -> str:
    return {"north": "north of", "south": "south of", "east": "east of", "west": "west of",
            "nearest": "nearest to", "between": "between"}.get(rel or "", "near")  # fmt: skip


def _fmt_t(t: float) -> str:
    return f"t = {t:.1f} s"


def _objects(instances: list[Instance]) -> list[dict]:
    return [i.as_dict() for i in instances[:20]]


def _frames(instances: list[Instance]) -> list[int]:
    return list(dict.fromkeys(f for i in instances for f in i.frame_ids))


class Reader:
    """One question's family reader over a source; ``read()`` dispatches on the family."""

    def __init__(self, parsed: ParsedQuestion, source: ObjectSource) -> None:
        self.p = parsed
        self.src = source
        self.window: tuple[float, float] | None = None
        self.note: str | None = None

    # --- restrictions ------------------------------------------------------------------------

    def _resolve_window(self) -> bool:
        """The question's time window, anchors resolved; False when an anchor was never seen."""
        span = self.p.time
        t0, t1 = span.t0, span.t1
        if span.after_anchor or span.before_anchor:
            anchor = primary(self._find(self.p.anchor)) if self.p.anchor else []
            if not anchor:
                self.note = f"I never saw the {span.after_anchor or span.before_anchor}"
                return False
            if span.after_anchor:
                t0 = min(i.first_seen for i in anchor)
            else:
                t1 = min(i.first_seen for i in anchor)
        if span.last_s is not None:
            self._find(self.p.target)  # read the subject's frames to learn the mission end
            end = self.src.latest_time()
            if end is not None:
                t0, t1 = max(0.0, end - span.last_s), end
        if t0 is not None or t1 is not None:
            self.window = (t0 if t0 is not None else 0.0, t1 if t1 is not None else math.inf)
        return True

    def _find(self, target: Target | None, near: tuple[float, float, float] | None = None,
              *, windowed: bool = True) -> list[Instance]:  # fmt: skip
        return self.src.find(
            Query(target=target, time_window=self.window if windowed else None,
                  uav_refs=self.p.uav_refs, near=near)
        )  # fmt: skip

    def _unknown_refs(self) -> str | None:
        """Why the question cannot be answered from this memory at all, if it cannot."""
        refs = [r for r in self.p.uav_refs]
        seen = self.src.seen_uavs()
        if refs and seen and not any(uav_matches(r, u) for r in refs for u in seen):
            return f"the memory holds no frames from UAV {', '.join(refs)}"
        if self.window is not None:
            t0, t1 = self.window
            read = self.src.frames()
            if not any(t0 <= e.time <= t1 for e in read):
                end = self.src.latest_time()
                if end is not None and t0 > end:
                    return f"the memory I read ends at {_fmt_t(end)}, before {_fmt_t(t0)}"
                return f"no frame I read lies between {_fmt_t(t0)} and {_fmt_t(min(t1, 1e9))}"
        return None

    def _subject(self, *, uncoloured: bool = False, all_instances: bool = False) -> list[Instance]:
        """The subject's instances (the well-supported ones: :func:`primary`), narrowed by a
        spatial relation to a reference if asked. ``uncoloured``: any colour (attribute asks)."""
        target = self.p.target
        if uncoloured and target is not None and target.colour is not None:
            target = Target(target.entity, None, target.attributes, target.free_text)
        found = self._find(target)
        found = found if all_instances else primary(found)
        if self.p.relation in (None, "nearest") or self.p.reference is None:
            return found
        refs = primary(self._find(self.p.reference, windowed=False))
        if not refs:
            self.note = f"I never saw the {self.p.reference.text}"
            return []
        return [i for i in found if self._related(i, strongest(refs))]

    def _related(self, inst: Instance, ref: Instance, ref2: Instance | None = None) -> bool:
        if inst.id == ref.id and inst.source == ref.source:
            return False
        dx = inst.position[0] - ref.position[0]
        dy = inst.position[1] - ref.position[1]
        dist = math.hypot(dx, dy)
        rel = self.p.relation
        if rel == "near":
            return 0.5 < dist <= NEAR_M + inst.radius_m + ref.radius_m
        if rel in ("north", "south", "east", "west"):
            ux, uy = {"north": (0, 1), "south": (0, -1), "east": (1, 0), "west": (-1, 0)}[rel]
            along = dx * ux + dy * uy
            return 0 < along <= SECTOR_M and abs(dx * uy - dy * ux) <= along
        if rel == "between" and ref2 is not None:
            ax, ay = ref.position[:2]
            bx, by = ref2.position[:2]
            seg = math.hypot(bx - ax, by - ay) or 1.0
            t = ((inst.position[0] - ax) * (bx - ax) + (inst.position[1] - ay) * (by - ay)) / seg**2
            off = abs((bx - ax) * (ay - inst.position[1]) - (ax - inst.position[0]) * (by - ay))
            return 0.0 < t < 1.0 and off / seg <= BETWEEN_M + inst.radius_m
        return False

    # --- dispatch ----------------------------------------------------------------------------

    def read(self) -> ReaderAnswer:
        if not self._resolve_window():
            return ReaderAnswer("unknown", f"I cannot place that in time: {self.note}.",
                                confidence=0.05, reason=self.note)  # fmt: skip
        family: Callable[[], ReaderAnswer] = getattr(self, f"_{self.p.family}", self._unsupported)
        ans = family()
        why = self._unknown_refs()
        if why is not None:
            return ReaderAnswer("unknown", f"I cannot answer that: {why}.", confidence=0.02,
                                reason=why, supporting_ids=ans.supporting_ids)  # fmt: skip
        return ans

    def _unsupported(self) -> ReaderAnswer:
        return ReaderAnswer("unknown", "I cannot answer that kind of question from the memory.",
                            confidence=0.0)  # fmt: skip

    def _none(self, what: str) -> ReaderAnswer:
        note = f" ({self.note})" if self.note else ""
        return ReaderAnswer(
            "unknown", f"I found no {what} in the memory{note}, so I cannot say.",
            confidence=conf.absent(self.src), reason="not found",
        )  # fmt: skip

    # --- families ----------------------------------------------------------------------------

    def _yes_no(self) -> ReaderAnswer:
        found = self._subject()
        if self.window is not None:  # a lone in-window mention is most likely an error
            found = [i for i in found if i.observations >= 2]
        seen = bool(found)
        yes = (not seen) if self.p.negated else seen
        what = self.p.target_text
        if seen:
            uavs = sorted({u for i in found for u in i.uav_ids})
            text = f"a {what} was seen by {', '.join(uavs)}"
            c = conf.presence(found)
        else:
            uavs, text, c = [], f"no {what} was seen", conf.absent(self.src)
        if self.p.relation and self.p.reference is not None:
            text += f" {_rel_words(self.p.relation)} the {self.p.reference.text}"
        return ReaderAnswer(
            "yes_no", f"{'Yes' if yes else 'No'}, {text}.", yes_no=yes, uav_ids=uavs,
            supporting_ids=_frames(found), objects=_objects(found), confidence=c,
            count=len(found),
        )  # fmt: skip

    def _which(self) -> ReaderAnswer:
        found = self._subject()
        if not found:
            return self._none(self.p.target_text)
        uavs = sorted({u for i in found for u in i.uav_ids})
        n = len(uavs)
        return ReaderAnswer(
            "which",
            f"The {self.p.target_text} was seen by {_words(n)} UAV{'' if n == 1 else 's'}: "
            f"{', '.join(uavs)}.",
            uav_ids=uavs, supporting_ids=_frames(found), objects=_objects(found),
            confidence=conf.presence(found),
        )  # fmt: skip

    def _where(self) -> ReaderAnswer:
        found = self._subject()
        if not found:
            return self._none(self.p.target_text)
        best = strongest(found)
        pos = [round(v, 3) for v in best.position]
        return ReaderAnswer(
            "where",
            f"The {best.name} is at [{pos[0]:.2f}, {pos[1]:.2f}, {pos[2]:.2f}] "
            f"(±{best.radius_m:.0f} m).",
            position=pos, position_source="projected_detection" if best.radius_m <= 5 else
            "observer_pose", uav_ids=best.uav_ids, supporting_ids=best.frame_ids,
            objects=_objects(found), confidence=conf.presence([best]),
        )  # fmt: skip

    def _when(self) -> ReaderAnswer:
        found = self._subject()
        if not found:
            return self._none(self.p.target_text)
        intervals = sorted([iv for i in found for iv in i.intervals])
        mode = self.p.when_mode or "first"
        t = intervals[-1][1] if mode == "last" else intervals[0][0]
        who = sorted({u for i in found for u in i.uav_ids})
        if mode == "every":
            spans = "; ".join(f"{a:.1f}–{b:.1f} s" for a, b in intervals[:10])
            text = f"The {self.p.target_text} was in view {_words(len(intervals))} times: {spans}."
        else:
            text = f"The {self.p.target_text} was {mode} seen at {_fmt_t(t)}."
        return ReaderAnswer(
            "when", text, time=float(t), times=[iv[0] for iv in intervals], intervals=intervals,
            uav_ids=who, supporting_ids=_frames(found), objects=_objects(found),
            confidence=conf.presence(found),
        )  # fmt: skip

    def _count(self) -> ReaderAnswer:
        found = self._subject(all_instances=True)
        located = any(i.located for i in found)  # the memory's frames carry detections
        other = self._other_kind(found) | self._misnamed(found)
        solid = [
            i for i in found
            if i.observations >= MIN_COUNT_OBS and (i.located > 0 or not located)
            and i.id not in other
        ]  # fmt: skip
        n = len(solid)
        noun = self.p.target_text or "thing"
        return ReaderAnswer(
            "count", f"I count {_words(n)} distinct {_plural(noun, n)}.", count=n,
            uav_ids=sorted({u for i in solid for u in i.uav_ids}), supporting_ids=_frames(solid),
            objects=_objects(solid),
            confidence=conf.count(solid, found, self.src, other_kind=other),
        )  # fmt: skip

    def _misnamed(self, found: list[Instance]) -> frozenset[int]:
        """Index instances that are a better-seen object seen under another name in a few of
        its frames: at most ``FRAGMENT_MAX_OBS`` sightings, within ``FRAGMENT_REACH`` fusion
        gates of an instance a detector placed that was seen ``FRAGMENT_RATIO`` times as
        often, and never in a frame with it (two objects in one frame are two objects) — the
        bicycle a detector and a captioner called an e-scooter in 9 of its 182 views. The
        frame path joins its own fragments while fusing (``instances._absorb_colour_errors``)."""
        out: set[int] = set()
        if not any(i.source == "index" for i in found):
            return frozenset()
        from services.objects.fuse import GATE_MARGIN_M  # the index's own fusion gate

        for i in found:
            if i.source != "index" or not MIN_COUNT_OBS <= i.observations <= FRAGMENT_MAX_OBS:
                continue
            reach = FRAGMENT_REACH * (2 * max(i.radius_m, DETECTION_RADIUS_M) + GATE_MARGIN_M)
            near = (i.position[0], i.position[1], reach)
            frames = set(i.frame_ids)
            for j in self.src.find(Query(target=None, near=near)):
                gate = math.hypot(i.radius_m, j.radius_m) + GATE_MARGIN_M
                if (
                    j.id != i.id and j.located > 0
                    and j.observations >= FRAGMENT_RATIO * i.observations
                    and i.distance_m(j.position) <= FRAGMENT_REACH * gate
                    and not frames & set(j.frame_ids)
                ):  # fmt: skip
                    out.add(i.id)
                    break
        return frozenset(out)

    def _other_kind(self, found: list[Instance]) -> frozenset[int]:
        """The instances that are another kind than the question's although a phrase of theirs
        matched: their main name (what most of their sightings call them), or the detector's
        word in most of their sightings, names a kind that is neither the question's nor a
        more general one of it (a taxi some captions call "a car"; a bicycle a captioner kept
        calling a scooter, boxed as a bicycle). The product's lexicon decides what is a kind of
        what; an instance with one name only is what it was found as."""
        target = self.p.target
        if target is None:
            return frozenset()
        kind = Target(target.entity, None, (), target.free_text)  # the kind, not its states
        lex = getattr(self.src, "lex", None) or default_lexicon()
        out = set()
        for i in found:
            names = [i.label] if len(set(i.labels)) > 1 else []
            det = i.attributes.get("detector") or {}
            top = max(det, key=lambda w: det[w]) if det else None
            if top is not None and 2 * det[top] >= i.observations:
                names.append(top)
            if any(_another_kind(kind, w, lex) for w in names):
                out.add(i.id)
        return frozenset(out)

    def _attribute(self) -> ReaderAnswer:
        found = self._subject(uncoloured=True)
        coloured = [i for i in found if i.colour]
        if not coloured:
            return self._none(f"coloured {self.p.target_text}")
        best = max(coloured, key=lambda i: i.observations)
        colours = best.attributes.get("colour") or {}
        support = colours.get(best.colour or "", 0) / max(1, sum(colours.values()))
        return ReaderAnswer(
            "attribute", f"The {best.label} was {best.colour}.", attribute=best.colour,
            uav_ids=best.uav_ids, supporting_ids=best.frame_ids, objects=_objects(coloured),
            confidence=conf.attribute(best, support, len(coloured)),
        )  # fmt: skip

    def _duration(self) -> ReaderAnswer:
        found = self._subject()
        if not found:
            return self._none(self.p.target_text)
        best = strongest(found)
        frame_s = conf.frame_period(best)
        total = sum(b - a + frame_s for a, b in best.intervals)
        return ReaderAnswer(
            "duration", f"The {best.name} was in view for about {total:.1f} seconds in total.",
            duration_s=round(total, 3), intervals=best.intervals, uav_ids=best.uav_ids,
            supporting_ids=best.frame_ids, objects=_objects([best]),
            confidence=conf.presence([best]),
        )  # fmt: skip

    def _order(self) -> ReaderAnswer:
        if self.p.other is None or self.p.target is None:
            return self._unsupported()
        a, b = primary(self._find(self.p.target)), primary(self._find(self.p.other))
        if not a or not b:
            return self._none(self.p.target_text if not a else self.p.other.text)
        ta, tb = min(i.first_seen for i in a), min(i.first_seen for i in b)
        later = self.p.order_word == "last"
        first, second = (a, b) if ta <= tb else (b, a)
        names = (self.p.target_text, self.p.other.text) if ta <= tb else (
            self.p.other.text, self.p.target_text)  # fmt: skip
        pick = names[1] if later else names[0]
        yes = None
        text = f"The {names[0]} came first ({_fmt_t(min(ta, tb))}), then the {names[1]}."
        if self.p.yes_no_form:
            after = "after" in self.p.question.lower() or "later" in self.p.question.lower()
            yes = (ta > tb) if after else (ta < tb)
            text = f"{'Yes' if yes else 'No'}. " + text
        return ReaderAnswer(
            "order", text, yes_no=yes, attribute=pick, time=min(ta, tb),
            objects=_objects([first[0], second[0]]),
            supporting_ids=_frames([first[0], second[0]]),
            confidence=conf.order(a, b, abs(ta - tb)),
        )  # fmt: skip

    def _relation(self) -> ReaderAnswer:
        ref_t = self.p.reference
        if ref_t is None:
            return self._unsupported()
        refs = primary(self._find(ref_t, windowed=False))
        if not refs:
            return self._none(ref_t.text)
        ref = strongest(refs)
        ref2, margin = None, 1.0
        if self.p.relation == "between":
            if self.p.reference2 is None or not (r2 := primary(self._find(self.p.reference2))):
                return self._none(self.p.reference2.text if self.p.reference2 else "second place")
            ref2 = strongest(r2)
        if self.p.relation == "nearest":
            cands = [i for i in primary(self._find(self.p.target)) if i.id != ref.id]
            cands.sort(key=lambda i: i.distance_m(ref.position))
            found = cands[:1]
            if len(cands) > 1:  # a runner-up about as near: the pick rests on metres of error
                gap = cands[1].distance_m(ref.position) - cands[0].distance_m(ref.position)
                margin = min(1.0, gap / (NEAREST_MARGIN_M + ref.radius_m + cands[0].radius_m))
        else:
            reach = SECTOR_M if self.p.relation in ("north", "south", "east", "west") else (
                NEAR_M + 3 * ref.radius_m)  # fmt: skip
            if ref2 is not None:
                mid = [(ref.position[k] + ref2.position[k]) / 2 for k in (0, 1)]
                reach = ref.distance_m(ref2.position) / 2 + BETWEEN_M
                near = (mid[0], mid[1], reach)
            else:
                near = (ref.position[0], ref.position[1], reach)
            found = [i for i in self._find(self.p.target, near) if self._related(i, ref, ref2)]
            found.sort(key=lambda i: i.distance_m(ref.position))
        if not found:
            return ReaderAnswer(
                "objects", f"I saw nothing {_rel_words(self.p.relation)} the {ref_t.text}.",
                confidence=conf.absent(self.src) * 0.8, supporting_ids=ref.frame_ids,
            )  # fmt: skip
        names = list(dict.fromkeys(i.name for i in found))
        return ReaderAnswer(
            "objects", f"{_list(['the ' + n for n in names]).capitalize()} "
            f"{'is' if len(names) == 1 else 'are'} {_rel_words(self.p.relation)} the {ref_t.text}.",
            attribute=found[0].name, position=[round(v, 3) for v in found[0].position],
            uav_ids=sorted({u for i in found for u in i.uav_ids}), objects=_objects(found),
            supporting_ids=_frames(found), confidence=conf.presence(found[:1]) * margin,
        )  # fmt: skip

    def _describe(self) -> ReaderAnswer:
        found = self._find(self.p.target)
        if any(i.observations >= 2 for i in found):  # a lone mention is most likely an error
            found = [i for i in found if i.observations >= 2]
        who = ", ".join(f"UAV {r}" for r in self.p.uav_refs) or "the drones"
        when = ""
        if self.window is not None:
            when = f" between {_fmt_t(self.window[0])} and {_fmt_t(min(self.window[1], 1e9))}"
        if not found:
            return ReaderAnswer(
                "describe", f"{who.capitalize() if who[0].islower() else who} saw nothing "
                f"notable{when}.", confidence=conf.absent(self.src) * 0.8,
            )  # fmt: skip
        names = list(dict.fromkeys(i.name for i in found))
        return ReaderAnswer(
            "describe", f"{who[0].upper() + who[1:]} saw {_list(['a ' + n for n in names])}{when}.",
            uav_ids=sorted({u for i in found for u in i.uav_ids}), objects=_objects(found),
            supporting_ids=_frames(found), confidence=conf.describe(found),
        )  # fmt: skip


def _another_kind(kind: Target, word: str, lex: Lexicon) -> bool:
    """Whether ``word`` names neither ``kind`` (or a kind of it) nor a more general kind."""
    if target_grade(kind, word, lex) is not None:
        return False
    for m in lex.mentions(word):  # "vehicle" for a car: more general, not another kind
        if target_grade(Target(m.entity), kind.entity.label, lex) is not None:
            return False
    return True


def primary(found: list[Instance]) -> list[Instance]:
    """The instances an answer should rest on: well supported relative to the best one.

    A lone caption error (a hallucinated or mis-coloured mention) becomes an instance of its
    own with one or two observations; next to an instance seen in dozens of frames it is noise.
    An instance a detector placed in at least two frames is independent evidence of a thing
    (the second car of "the car next to the truck"), whatever the best one's count.
    """
    if not found:
        return found
    best = max(i.observations for i in found)
    floor = max(2, 0.3 * best) if best >= 3 else 1
    return [
        i for i in found
        if i.observations >= floor or (i.located > 0 and i.observations >= MIN_COUNT_OBS)
    ]  # fmt: skip


def strongest(found: list[Instance]) -> Instance:
    """The instance "the X" most likely means: placed by a detector, then seen most often (a
    caption error that matched the words exactly is not the thing the question names)."""
    return max(found, key=lambda i: (i.located > 0, i.observations, i.similarity))


def read_family(parsed: ParsedQuestion, source: ObjectSource) -> ReaderAnswer:
    """The typed answer to ``parsed`` from ``source``'s instances (raw confidence)."""
    return Reader(parsed, source).read()
