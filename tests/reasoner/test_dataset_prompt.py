"""A prompt built from the real CARMA scene's crops goes over the wire intact."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from carma.config import Configuration
from carma.datasets import CarmaScene
from carma.reasoner import ObjectGallery, build_prompt, encode_image, get_reasoner
from fakes.openai_server import FAKE_KEY, MODEL, FakeOpenAIServer, Reply

pytestmark = pytest.mark.dataset


def test_real_crops_round_trip(scene_dir: Path, openai_key: str, tmp_path: Path) -> None:
    scene = CarmaScene.open(scene_dir)
    objects = [(o.id, o.image) for o in scene.objects]
    gallery = ObjectGallery(objects, width=256)
    frames = [ref.load() for ref in scene.frames[:4]]
    person = frames[-1].persons[0]
    crops = [encode_image(f.persons[0].crop, 256, "crop") for f in frames]
    prompt = build_prompt(
        person_id=person.person_id,
        timestamp=frames[-1].timestamp,
        configuration=Configuration.TRIGGER_PREV,
        gallery=gallery,
        person_images=crops,
        previous=None,
        label=None,
    )
    last_object = scene.object_ids()[-1]
    answer_text = json.dumps(
        {"action": "grasp", "object": last_object, "on": "", "relation": "", "robot_interaction": False}
    )
    with FakeOpenAIServer(expected_key=FAKE_KEY, expected_model=MODEL) as server:
        server.script(Reply(answer_text))
        with get_reasoner(f"openai:{MODEL}", base_url=server.base_url, cache_dir=tmp_path) as reasoner:
            answer = reasoner.answer(prompt)
        [request] = server.requests
        assert server.problems == []  # every crop arrived as a decodable JPEG data URL
    assert request.object_ids == scene.object_ids()
    assert len(request.captions) == len(objects) + 4
    assert answer.triplet is not None and answer.triplet.object == last_object
    [entry] = tmp_path.rglob("*.json")
    data = json.loads(entry.read_text())
    assert (data["person"], data["t"]) == (person.person_id, frames[-1].timestamp)
