"""The entities the extractive pipeline can recognise in questions and captions.

Captions are free text written by a VLM (or the simulator), so matching needs more than a string
search: plural forms, synonyms ("fire engine" = "fire truck"), colours ("blue car" must not match
"green car"), negations ("no people visible") and generic words ("any vehicle") all change what a
caption says about an entity.

The vocabulary is open: the entity table below is general English (kinds, synonyms, parents),
never a simulator's class table; a noun it does not list is matched as free text by its lemma
(``lemminflect``), typos are corrected against the known words with ``rapidfuzz``, and words
the table cannot relate are left to embedding similarity (the memory's and the object index's).
Adjectives other than colours ("stranded", "injured", "electric") are kept as attributes, so
"a stranded car" is a car with the state "stranded", not a class of its own.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import lru_cache

COLOURS: frozenset[str] = frozenset(
    {
        "red", "blue", "green", "yellow", "white", "black", "grey", "gray", "orange", "purple",
        "pink", "brown", "silver", "gold", "beige", "cyan", "magenta", "maroon", "navy", "teal",
        "dark", "light",
    }
)  # fmt: skip
_COLOUR_CANON = {"gray": "grey"}
# "dark"/"light" only shade a following colour; alone they are not a colour.
_SHADES = frozenset({"dark", "light"})

_NEGATORS = frozenset({"no", "without", "not", "never", "nor", "none"})
_LIST_JOINERS = frozenset({"or", "and", "nor"})
_BREAKERS = frozenset({"and", "or", "with", "of", "in", "on", "at", "near", "by"})
_STOPWORDS = frozenset(
    {
        "a", "an", "the", "some", "any", "one", "two", "three", "four", "several", "many", "is",
        "are", "was", "were", "there", "see", "saw", "seen", "of", "this", "that", "these",
        "those", "my", "your", "its", "their", "where", "which", "when", "what", "did", "does",
        "do", "has", "have", "had", "me", "to", "find", "locate", "spot", "spotted",
    }
)  # fmt: skip

# Words the matcher treats as one kind though a lemmatiser keeps them apart.
_IRREGULAR_PLURALS = {"people": "person", "persons": "person", "busses": "bus", "police": "police"}
_NO_LEMMA = frozenset(
    {"is", "was", "as", "has", "this", "us", "its", "gas", "bus", "grass", "glass", "cross",
     "campus", "status", "news", "series", "does", "yes", "less", "across", "towards"}
)  # fmt: skip


@lru_cache(maxsize=8192)
def singular(word: str) -> str:
    """The noun lemma of ``word`` ("trucks" → "truck", "lorries" → "lorry") via lemminflect."""
    if word in _IRREGULAR_PLURALS:
        return _IRREGULAR_PLURALS[word]
    if word in _NO_LEMMA or len(word) <= 3 or not word.isalpha():
        return word
    from lemminflect import getAllLemmas, getLemma

    known = getAllLemmas(word)
    if known and "NOUN" not in known:
        return word  # "parked", "nearest": not a noun form, nothing to singularise
    lemmas = known.get("NOUN") or getLemma(word, upos="NOUN")
    return lemmas[0] if lemmas else word


_TOKEN_RE = re.compile(r"[a-z0-9]+(?:[-'][a-z0-9]+)*")


def tokens(text: str) -> list[str]:
    """Lower-case word tokens with hyphens split ("fire-truck" → ["fire", "truck"])."""
    out: list[str] = []
    for tok in _TOKEN_RE.findall(text.lower()):
        out.extend(part for part in re.split(r"[-']", tok) if part)
    return out


@dataclass(frozen=True)
class Entity:
    """A kind of thing a drone can see: a label, its synonyms, and the kinds it belongs to.

    ``kinds`` holds the label and every more generic label (a fire truck is a truck and a
    vehicle), so a question about a "vehicle" matches a caption mentioning a fire truck.
    """

    label: str
    category: str
    synonyms: tuple[str, ...] = ()
    parents: tuple[str, ...] = ()

    @property
    def kinds(self) -> frozenset[str]:
        return frozenset((self.label, *self.parents, self.category))

    @property
    def names(self) -> tuple[str, ...]:
        return (self.label, *self.synonyms)


@dataclass(frozen=True)
class Mention:
    """One occurrence of an entity in a text, with its colour and whether it is negated."""

    entity: Entity
    colour: str | None
    start: int  # token index
    end: int
    negated: bool = False
    attributes: tuple[str, ...] = ()


def _e(label: str, category: str, synonyms: str = "", parents: str = "") -> Entity:
    split = lambda s: tuple(x.strip() for x in s.split(",") if x.strip())  # noqa: E731
    return Entity(label, category, split(synonyms), split(parents))


GENERAL_ENTITIES: tuple[Entity, ...] = (
    # generic words, matched by category
    _e("vehicle", "vehicle", "car or truck,automobile,motor vehicle"),
    _e("person", "person", "human,individual,figure,someone,people,casualty"),
    _e("landmark", "landmark", ""),
    _e("event", "event", "incident"),
    # vehicles
    _e("car", "vehicle", "sedan,hatchback,coupe,suv,automobile,passenger car,jeep"),
    _e("fire truck", "vehicle", "fire engine,firetruck,fire apparatus,fire vehicle", "truck"),
    _e("police car", "vehicle", "police vehicle,patrol car,cop car,police cruiser"),
    _e("ambulance", "vehicle", "emergency vehicle,paramedic vehicle"),
    _e("truck", "vehicle", "lorry,pickup,pickup truck,semi truck,semi,trailer truck"),
    _e("bus", "vehicle", "coach,minibus,school bus"),
    _e("van", "vehicle", "minivan,delivery van"),
    _e("taxi", "vehicle", "cab,taxicab"),
    _e("motorcycle", "vehicle", "motorbike,moped"),
    _e("scooter", "vehicle", "e scooter,electric scooter,kick scooter"),
    _e("traffic cone", "object", "road cone,safety cone,cone"),
    _e("umbrella", "object", "parasol"),
    _e("bicycle", "vehicle", "bike,cycle"),
    _e("tractor", "vehicle", "farm vehicle"),
    _e("excavator", "vehicle", "digger,backhoe,bulldozer,construction vehicle"),
    _e("crane", "vehicle", "crane truck"),
    _e("boat", "vehicle", "ship,vessel,kayak,canoe"),
    _e("train", "vehicle", "tram,railcar"),
    # people
    _e("pedestrian", "person", "walker,passer by,passerby", "person"),
    _e("man", "person", "guy,gentleman", "person"),
    _e("woman", "person", "lady,girl", "person"),
    _e("child", "person", "kid,boy,toddler", "person"),
    _e("worker", "person", "construction worker,laborer,labourer", "person"),
    _e("firefighter", "person", "fireman,firemen", "person"),
    _e("police officer", "person", "policeman,cop,officer", "person"),
    _e("cyclist", "person", "bicyclist,biker,rider", "person"),
    _e("crowd", "person", "group of people,gathering", "person"),
    # landmarks and places
    _e("basketball court", "landmark", "basketball field,basketball ground"),
    _e("tennis court", "landmark", ""),
    _e("soccer field", "landmark", "football field,football pitch,soccer pitch,sports field"),
    _e("swimming pool", "landmark", "pool"),
    _e("playground", "landmark", ""),
    _e("statue", "landmark", "sculpture,monument,memorial"),
    _e("fountain", "landmark", ""),
    _e("fire hydrant", "landmark", "hydrant"),
    _e("fire station", "landmark", "firehouse", "building"),
    _e(
        "residential building",
        "landmark",
        "apartment building,apartment block,apartments",
        "building",
    ),
    _e("building", "landmark", "office building,tower block,structure,skyscraper"),
    _e("house", "landmark", "home,cottage,villa", "building"),
    _e("church", "landmark", "chapel,cathedral", "building"),
    _e("warehouse", "landmark", "depot,storage building", "building"),
    _e("gas station", "landmark", "petrol station,filling station,fuel station"),
    _e("parking lot", "landmark", "car park,parking area,parking garage"),
    _e("bridge", "landmark", "overpass,viaduct"),
    _e("tower", "landmark", "water tower,radio tower,pylon"),
    _e("park", "landmark", "garden,green space"),
    _e("tree", "landmark", "trees,palm tree"),
    _e("intersection", "landmark", "crossroads,junction,crossing"),
    _e("roundabout", "landmark", "traffic circle"),
    _e("road", "landmark", "street,highway,avenue,lane"),
    _e("traffic light", "landmark", "traffic signal,stoplight"),
    _e("container", "landmark", "shipping container"),
    _e("solar panel", "landmark", "solar array,solar farm"),
    _e("tent", "landmark", "canopy,gazebo"),
    # events
    _e("fire", "event", "blaze,flames,burning"),
    _e("smoke", "event", "smoke plume"),
    _e("accident", "event", "crash,collision,car crash,wreck"),
    _e("flood", "event", "flooding,flooded area"),
    _e("traffic jam", "event", "congestion,traffic queue"),
    _e("construction site", "event", "construction,roadworks,road works"),
)


MENTION_CACHE_SIZE = 65536  # texts whose mentions a lexicon keeps (Mention is immutable)


@dataclass
class Lexicon:
    """Entities indexed by their token sequences, matched longest first."""

    entities: list[Entity] = field(default_factory=list)
    by_label: dict[str, Entity] = field(default_factory=dict)
    _phrases: dict[tuple[str, ...], Entity] = field(default_factory=dict)
    _max_len: int = 1
    _vocab: tuple[str, ...] | None = None
    # text -> its mentions: captions recur (a slow or hovering UAV, a memory of 10⁵ frames
    # with 10³ distinct captions), and a question reads hundreds of them
    _seen: dict[str, tuple[Mention, ...]] = field(default_factory=dict, repr=False, compare=False)

    def add(self, entity: Entity) -> None:
        """Add or extend an entity; a later entry with the same label adds synonyms."""
        self._vocab = None
        self._seen.clear()
        old = self.by_label.get(entity.label)
        if old is not None:
            merged = tuple(dict.fromkeys((*old.synonyms, *entity.synonyms)))
            parents = tuple(dict.fromkeys((*old.parents, *entity.parents)))
            entity = Entity(old.label, old.category, merged, parents)
            self.entities = [e for e in self.entities if e.label != old.label]
        self.entities.append(entity)
        self.by_label[entity.label] = entity
        for name in entity.names:
            key = tuple(singular(t) for t in tokens(name))
            if key and (key not in self._phrases or self._phrases[key].label == entity.label):
                self._phrases[key] = entity
                self._max_len = max(self._max_len, len(key))
        # a phrase owned by a replaced entity must point at the merged one
        for key, ent in list(self._phrases.items()):
            if ent.label == entity.label:
                self._phrases[key] = entity

    def mentions(self, text: str) -> list[Mention]:
        """Every entity mentioned in ``text``, longest phrase first, with colour and negation."""
        found = self._seen.get(text)
        if found is None:
            if len(self._seen) >= MENTION_CACHE_SIZE:
                self._seen.clear()
            found = self._seen[text] = tuple(self._scan(text))
        return list(found)

    def _scan(self, text: str) -> list[Mention]:
        raw = tokens(text)
        toks = [singular(t) for t in raw]
        out: list[Mention] = []
        i = 0
        while i < len(toks):
            found = None
            for n in range(min(self._max_len, len(toks) - i), 0, -1):
                ent = self._phrases.get(tuple(toks[i : i + n]))
                if ent is not None:
                    found = (ent, n)
                    break
            if found is None:
                i += 1
                continue
            ent, n = found
            prev = out[-1] if out else None
            prev_end = prev.end if prev else 0
            colour, attrs = _modifiers(raw, i, prev_end)
            negated = _negated(toks, i, prev_end)
            # "no vehicles or people": a negation carries over a coordinated list
            if prev is not None and prev.negated and i - prev_end <= 2:
                negated = negated or all(t in _LIST_JOINERS for t in toks[prev_end:i])
            out.append(Mention(ent, colour, i, i + n, negated, attrs))
            i += n
        return out


def _modifiers(toks: list[str], start: int, floor: int = 0) -> tuple[str | None, tuple[str, ...]]:
    """The colour and other adjectives in the few tokens before an entity ("a big red car")."""
    colour = None
    attrs: list[str] = []
    j = start - 1
    while j >= floor and start - j <= 3:
        tok = toks[j]
        if tok in COLOURS and tok not in _SHADES:
            if colour is None:
                colour = _COLOUR_CANON.get(tok, tok)
        elif tok in _SHADES:
            pass
        elif tok in _STOPWORDS or tok in _NEGATORS or tok in _BREAKERS:
            break
        else:
            attrs.append(tok)
        j -= 1
    return colour, tuple(reversed(attrs))


def _negated(toks: list[str], start: int, floor: int = 0) -> bool:
    """True for "no cars", "without a truck", "not a fire" (a negator within 3 tokens before,
    not reaching back past the previous mention: "no people, a car" does not negate the car)."""
    window = toks[max(floor, start - 3) : start]
    return any(t in _NEGATORS for t in window)


@lru_cache(maxsize=1)
def default_lexicon() -> Lexicon:
    """The general entities (built once per process); no simulator class table."""
    lex = Lexicon()
    for ent in GENERAL_ENTITIES:
        lex.add(ent)
    return lex


# States a question may ask about, in groups of words a caption may use for the same state
# (general English; WordNet would give these, but no PyPI package ships its data offline).
STATE_GROUPS: tuple[frozenset[str], ...] = (
    frozenset({"stranded", "abandoned", "stalled", "broken", "disabled", "stuck"}),
    frozenset({"injured", "wounded", "hurt", "casualty", "hurting"}),
    frozenset({"fallen", "downed", "toppled", "uprooted", "collapsed"}),
    frozenset({"overturned", "flipped", "capsized", "upturned", "upside"}),
    frozenset({"burning", "ablaze", "smoking"}),
)
_STATE_OF = {w: g for g in STATE_GROUPS for w in g}


def state_words(attributes: tuple[str, ...]) -> list[frozenset[str]]:
    """The state groups among a question's attributes ("stranded" → its synonyms)."""
    return [_STATE_OF[a] for a in attributes if a in _STATE_OF]


def matches(
    target: Entity, colour: str | None, mention: Mention, attributes: tuple[str, ...] = ()
) -> str | None:
    """How a caption mention fits a question's target: ``"strong"``, ``"weak"`` or None.

    Weak means the caption names the entity but no colour while the question asks for one; a
    different colour, a negated mention, or a mention lacking a state the question asks for
    ("a stranded car": the caption must say stranded, abandoned, stalled, …) is no match.
    """
    if mention.negated:
        return None
    for group in state_words(attributes):
        if group in (_STATE_OF.get(a) for a in mention.attributes):
            continue
        return None
    ment = mention.entity
    if target.label not in ment.kinds:
        # "a blue vehicle" in a caption is a blue car to a question about one
        # (only with a colour on both sides: "a vehicle" alone says nothing about a car)
        generic = ment.label == ment.category and target.category == ment.label
        if generic and colour is not None and mention.colour == colour:
            return "strong"
        return None
    if colour is None or mention.colour == colour:
        return "strong"
    if mention.colour is None:
        return "weak"
    return None


# Question words a typo may hit ("wich drone", "were is the bus"): corrected like entity words.
_CUE_WORDS = frozenset(
    {
        "which", "where", "when", "what", "how", "many", "drone", "drones", "colour", "color",
        "first", "last", "seen", "there", "long", "nearest", "closest", "north", "south", "east",
        "west", "between", "next", "spotted", "observed", "uav", "uavs", "parked", "before",
        "after", "every", "anywhere", "vehicle", "vehicles",
    }
)  # fmt: skip


def _vocabulary(lex: Lexicon) -> tuple[str, ...]:
    if lex._vocab is not None:
        return lex._vocab
    words: set[str] = set(COLOURS) | set(_CUE_WORDS) | set(_STATE_OF)
    for ent in lex.entities:
        for name in ent.names:
            words.update(t for t in tokens(name) if len(t) >= 3)
    lex._vocab = tuple(sorted(words))
    return lex._vocab


def _is_english(word: str) -> bool:
    from lemminflect import getAllLemmas

    return bool(getAllLemmas(word))


def correct_typos(text: str, lex: Lexicon, *, cutoff: float = 80.0) -> str:
    """``text`` with each unknown word replaced by the closest known one (``rapidfuzz``).

    A word is a typo candidate only when it is neither a known word nor an English word
    (``lemminflect``'s dictionary): "ambulanse" → "ambulance", "pedestrain" → "pedestrian",
    while "windmill" or "parked" stay as written.
    """
    from rapidfuzz import fuzz, process

    vocab = _vocabulary(lex)
    known = set(vocab)

    def fix(m: re.Match[str]) -> str:
        word = m.group(0)
        if len(word) < 4 or not word.isalpha() or word in known or _is_english(word):
            return word
        best = process.extractOne(word, vocab, scorer=fuzz.ratio, score_cutoff=cutoff)
        return best[0] if best else word

    return re.sub(r"[a-z]+", fix, text)
