"""An Ollama-compatible HTTP backend: a vision model a user serves locally (e.g.
`llama3.2-vision`) answers the structure question; its text goes through repair.

Protocol: POST {url}/api/chat with {"model", "messages": [{"role": "user", "content",
"images": [base64 PNG]}], "stream": false, "options": {"temperature", "seed"}} and the
answer in reply["message"]["content"]; or POST {url}/api/generate with {"model",
"prompt", "images", ...} and the answer in reply["response"]. Standard library only.
Ollama gives no log-probabilities, so the score of the k-th alternative is -k.
"""

import base64
import http.client
import json
import socket
import urllib.error
import urllib.request

from ..images import as_image
from . import prompt, repair
from .predictor import StructurePrediction, StructurePredictor, check_request

ENDPOINTS = ("chat", "generate")
MAX_REPLY_BYTES = 4 * 1024 * 1024


class BackendError(RuntimeError):
    """The HTTP backend did not give a usable answer: the message names the URL and the cause."""


def png_base64(image):
    import cv2

    ok, data = cv2.imencode(".png", as_image(image)[..., ::-1])
    if not ok:
        raise ValueError("could not encode the image as PNG")
    return base64.b64encode(data.tobytes()).decode("ascii")


class OllamaPredictor(StructurePredictor):
    def __init__(self, model="llama3.2-vision", url="http://127.0.0.1:11434", timeout=120.0, endpoint="chat",
                 fallback=None, retry=True, mapper=None):
        """fallback: a StructurePredictor used when an answer cannot be repaired (None: raise)."""
        if endpoint not in ENDPOINTS:
            raise ValueError("unknown endpoint %r (expected chat or generate)" % (endpoint,))
        self.model, self.url, self.timeout, self.endpoint = model, url.rstrip("/"), float(timeout), endpoint
        self.fallback, self.retry, self.mapper = fallback, retry, mapper
        self.source = "ollama:" + model

    def ask(self, question, image_b64, temperature=0.0, seed=0):
        """The model's answer text for one question and image."""
        options = {"temperature": temperature, "seed": seed}
        if self.endpoint == "chat":
            body = {"model": self.model, "stream": False, "options": options,
                    "messages": [{"role": "user", "content": question, "images": [image_b64]}]}
        else:
            body = {"model": self.model, "stream": False, "options": options, "prompt": question,
                    "images": [image_b64]}
        reply = self._post("/api/" + self.endpoint, body)
        try:
            text = reply["message"]["content"] if self.endpoint == "chat" else reply["response"]
        except (KeyError, TypeError):
            raise BackendError("%s/api/%s: the reply has no %s (got keys: %s)" % (
                self.url, self.endpoint, "message.content" if self.endpoint == "chat" else "response",
                ", ".join(sorted(reply)) if isinstance(reply, dict) else type(reply).__name__)) from None
        if not isinstance(text, str):
            raise BackendError("%s/api/%s: the answer is %s, not text" % (self.url, self.endpoint, type(text).__name__))
        return text

    def _post(self, path, body):
        where = self.url + path
        request = urllib.request.Request(where, json.dumps(body).encode("utf-8"),
                                         {"Content-Type": "application/json"}, method="POST")
        try:
            with urllib.request.urlopen(request, timeout=self.timeout) as response:
                data = response.read(MAX_REPLY_BYTES + 1)
        except urllib.error.HTTPError as e:
            raise BackendError("%s: HTTP %d %s%s" % (where, e.code, e.reason, _error_detail(e))) from None
        except urllib.error.URLError as e:
            reason = e.reason
            if isinstance(reason, (socket.timeout, TimeoutError)):
                raise BackendError("%s: no answer within %.0f s (timeout)" % (where, self.timeout)) from None
            raise BackendError("%s: cannot connect (%s)" % (where, reason)) from None
        except (socket.timeout, TimeoutError):
            raise BackendError("%s: no answer within %.0f s (timeout)" % (where, self.timeout)) from None
        except (http.client.HTTPException, ConnectionError, OSError) as e:
            raise BackendError("%s: the connection broke (%s)" % (where, e)) from None
        if len(data) > MAX_REPLY_BYTES:
            raise BackendError("%s: the reply is larger than %d bytes" % (where, MAX_REPLY_BYTES))
        try:
            return json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            raise BackendError("%s: the reply is not JSON (starts with %r)" % (where, data[:60])) from None

    def predict(self, image, category="auto", n=1):
        wanted = check_request(category, n)
        image_b64 = png_base64(image)
        question = prompt.question(wanted)
        out, seen = [], set()
        for k in range(n):
            text = self.ask(question, image_b64, temperature=0.0 if k == 0 else 0.8, seed=k)

            def retry(reason, k=k):
                if not self.retry:
                    return None
                return self.ask(prompt.retry_question(question, reason), image_b64, 0.0, seed=1000 + k)

            fallback = None
            if self.fallback is not None:
                def fallback(img, cat):
                    return self.fallback.predict(img, cat or "auto")[0].structure
            found, notes, _ = repair.resolve(text, wanted, image, retry, fallback, self.mapper)
            if found not in seen:
                seen.add(found)
                out.append(StructurePrediction(found, -float(len(out)), self.source, notes))
        return out


def _error_detail(error):
    """': <message>' from an Ollama error body {"error": "..."}, else ''."""
    try:
        body = json.loads(error.read(4096).decode("utf-8"))
        return ": " + str(body["error"])[:200]
    except (ValueError, KeyError, TypeError, UnicodeDecodeError, OSError):
        return ""
