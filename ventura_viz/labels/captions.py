"""Caption variants: an offline rule-based paraphraser, and optionally any OpenAI-compatible
chat endpoint that sees the image and the seed caption (as the paper does with a VLM)."""

from __future__ import annotations

import base64
import json
import re
import urllib.error
import urllib.request
from dataclasses import dataclass

import numpy as np

# Each group: phrases that mean the same in a navigation instruction.
VERB_GROUPS = [
    ["go to", "drive to", "head towards", "navigate to", "move to", "make your way to"],
    ["avoid", "keep away from", "stay clear of", "steer around", "give a wide berth to"],
    ["stay on", "keep to", "drive on", "remain on"],
    ["drive over", "stay on", "go across"],
    ["keep off", "avoid", "do not drive on", "stay off"],
    ["pass to the left of", "go around the left side of", "pass on the left of"],
    ["pass to the right of", "go around the right side of", "pass on the right of"],
    ["drive ahead", "go forward", "keep driving forward", "move ahead", "continue straight"],
]
NOUN_GROUPS = [
    ["traffic cone", "cone", "pylon"], ["trash can", "bin", "garbage can", "waste bin"],
    ["cardboard box", "box", "carton"], ["person", "pedestrian"], ["safety vest", "vest",
                                                                  "hi-vis vest"],
    ["garden hose", "hose"], ["pole", "post"], ["sidewalk", "pavement", "footpath"],
    ["grass", "lawn"], ["gravel", "gravel patch", "loose stones"], ["bench", "park bench"],
    ["chair", "seat"], ["ball", "ball on the ground"],
]


def _sub_options(text: str, groups: list[list[str]]) -> list[tuple[str, list[str]]]:
    found = []
    low = text.lower()
    for g in groups:
        for phrase in sorted(g, key=len, reverse=True):
            if re.search(rf"\b{re.escape(phrase)}\b", low):
                found.append((phrase, [p for p in g if p != phrase]))
                break
    return found


def paraphrase(caption: str, n: int = 4, seed: int = 0) -> list[str]:
    """Up to `n` distinct rewordings of `caption` (verbs, objects, spatial terms swapped)."""
    text = caption.strip()
    if not text:
        return []
    rng = np.random.default_rng(seed)
    options = _sub_options(text, VERB_GROUPS) + _sub_options(text, NOUN_GROUPS)
    if not options:
        return []
    out: list[str] = []
    for _ in range(8 * n):
        t = text
        for phrase, alts in options:
            if rng.random() < 0.75:
                alt = str(rng.choice(alts))
                t = re.sub(rf"\b{re.escape(phrase)}\b", alt, t, count=1, flags=re.IGNORECASE)
        if rng.random() < 0.3 and not t.lower().startswith("please"):
            t = "please " + t
        if t.lower() != text.lower() and t not in out:
            out.append(t)
        if len(out) >= n:
            break
    return out


@dataclass(frozen=True)
class ChatEndpoint:
    """An OpenAI-compatible `/chat/completions` endpoint (`base_url` ends before `/chat`)."""

    base_url: str
    api_key: str
    model: str = "gpt-4o-mini"
    timeout_s: float = 30.0

    def variants(self, image_jpeg: bytes, caption: str, n: int = 4) -> list[str]:
        """Ask for `n` rewordings of `caption` that fit the image. Raises RuntimeError with the
        reason on any failure (network, HTTP status, malformed reply)."""
        prompt = (f"A robot will follow this navigation instruction: \"{caption}\". Looking at "
                  f"the robot's camera image, write {n} different natural rewordings of the same "
                  "instruction, one per line, no numbering.")
        body = {"model": self.model, "messages": [{"role": "user", "content": [
            {"type": "text", "text": prompt},
            {"type": "image_url", "image_url": {
                "url": "data:image/jpeg;base64," + base64.b64encode(image_jpeg).decode()}}]}],
            "temperature": 0.7}
        req = urllib.request.Request(
            self.base_url.rstrip("/") + "/chat/completions", data=json.dumps(body).encode(),
            headers={"Content-Type": "application/json",
                     "Authorization": f"Bearer {self.api_key}"}, method="POST")
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                reply = json.loads(resp.read())
            text = reply["choices"][0]["message"]["content"]
        except urllib.error.HTTPError as exc:
            raise RuntimeError(f"caption endpoint answered HTTP {exc.code}") from exc
        except (urllib.error.URLError, TimeoutError, OSError) as exc:
            raise RuntimeError(f"caption endpoint unreachable ({exc})") from exc
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise RuntimeError("caption endpoint reply was not a chat completion") from exc
        lines = [re.sub(r"^[\s\-\*\d\.\)]+", "", ln).strip().strip('"') for ln in
                 str(text).splitlines()]
        return [ln for ln in lines if ln and ln.lower() != caption.lower()][:n]


def caption_variants(caption: str, count: int, *, seed: int = 0,
                     endpoint: "ChatEndpoint | None" = None, image=None
                     ) -> tuple[list[str], list[str]]:
    """Variants of a caption: `count` offline paraphrases, plus what `endpoint` suggests for the
    RGB `image` when one is configured. Returns (distinct variants, warnings); an endpoint that
    fails is a warning, never an error. Used by the auto-labeller and the app alike."""
    variants = paraphrase(caption, count, seed=seed)
    warnings: list[str] = []
    if endpoint is not None and image is not None:
        from ventura_viz.io.codecs import encode_jpeg

        try:
            variants += endpoint.variants(encode_jpeg(image), caption)
        except RuntimeError as exc:
            warnings.append(f"caption endpoint failed, offline variants only: {exc}")
    return [v for v in dict.fromkeys(variants) if v != caption], warnings
