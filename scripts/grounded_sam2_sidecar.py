#!/usr/bin/env python3
"""Reference mask sidecar for CDE-rs: Grounded-SAM2 behind the external mask protocol, version 1.

CDE-rs starts this script with `--masks "external:python3 scripts/grounded_sam2_sidecar.py ..."`
and talks to it over stdin/stdout (docs/external_masks.md has the byte layout):

    sidecar -> client  HELO  u32 version                                  (once, when models are loaded)
    client  -> sidecar FRAM  u64 episode_seed, u32 frame_index, u32 flags, u32 width, u32 height,
                             u32 channels, u32 concepts, (u32 length + UTF-8 name) per concept, image bytes
    sidecar -> client  MASK  u32 masks, u32 width, u32 height, width*height bytes (0/1) per mask
                       FAIL  UTF-8 message (this frame fails; the sidecar stays up)

Every message is a 4-byte tag, a little-endian u32 payload length and the payload. stdout carries
protocol bytes only: logs go to stderr. The script exits when stdin closes.

Backends:
  grounded-sam2 (default)  Grounding-DINO (Hugging Face transformers) finds a box per concept, SAM2
                           (facebookresearch/sam2, SAM2ImagePredictor) turns it into a mask.
                           --mode track (default, as in the CDE paper): detect on frames flagged
                           NEW_TRACK (first frame of an episode, or after a restart), then prompt SAM2
                           on each later frame with the previous mask's box, so the mask follows the
                           object; an object that is lost stays lost until the next episode. This is a
                           streaming approximation of SAM2's memory-based video tracking, which in the
                           official package needs the whole video up front.
                           --mode per-frame: detect on every frame (how the paper measured its IoU table).
                           Needs: pip install torch transformers pillow numpy
                                  pip install 'git+https://github.com/facebookresearch/sam2.git'
                           Models are downloaded by Hugging Face on first use (or point --dino-model and
                           --sam2-model at local copies).
  empty                    Replies with empty masks. A protocol smoke test needing only the standard
                           library; CDE-rs's tests run it.
"""

import argparse
import struct
import sys
import traceback

PROTOCOL_VERSION = 1
FLAG_NEW_TRACK = 1
MAX_PAYLOAD_BYTES = 64 << 20


def log(message):
    print(f"[grounded_sam2_sidecar] {message}", file=sys.stderr, flush=True)


# --- protocol -------------------------------------------------------------------------------


def read_exact(stream, size):
    """Reads exactly `size` bytes; None at a clean end of input before the first byte."""
    chunks, missing = [], size
    while missing:
        chunk = stream.read(missing)
        if not chunk:
            if missing == size:
                return None
            raise EOFError(f"input ended {missing} bytes into a {size}-byte read")
        chunks.append(chunk)
        missing -= len(chunk)
    return b"".join(chunks)


def read_message(stream):
    header = read_exact(stream, 8)
    if header is None:
        return None
    tag, length = header[:4], struct.unpack("<I", header[4:])[0]
    if length > MAX_PAYLOAD_BYTES:
        raise ValueError(f"message {tag!r} claims {length} bytes")
    payload = read_exact(stream, length) if length else b""
    if payload is None:
        raise EOFError("input ended inside a message")
    return tag, payload


def write_message(stream, tag, payload):
    stream.write(tag + struct.pack("<I", len(payload)) + payload)
    stream.flush()


class Frame:
    """A decoded FRAM message."""

    def __init__(self, payload):
        episode_seed, frame_index, flags, width, height, channels, count = struct.unpack_from("<QIIIIII", payload, 0)
        offset = 32
        names = []
        for _ in range(count):
            (length,) = struct.unpack_from("<I", payload, offset)
            offset += 4
            names.append(payload[offset : offset + length].decode("utf-8"))
            offset += length
        pixels = payload[offset:]
        if len(pixels) != width * height * channels:
            raise ValueError(f"image has {len(pixels)} bytes, expected {width}x{height}x{channels}")
        self.episode_seed, self.frame_index, self.flags = episode_seed, frame_index, flags
        self.width, self.height, self.channels = width, height, channels
        self.names, self.pixels = names, pixels

    @property
    def new_track(self):
        return bool(self.flags & FLAG_NEW_TRACK)


def encode_masks(width, height, masks):
    """`masks`: one bytes-like of width*height 0/1 values per concept."""
    body = b"".join(bytes(mask) for mask in masks)
    return struct.pack("<III", len(masks), width, height) + body


# --- backends -------------------------------------------------------------------------------


class EmptyBackend:
    """Empty masks for every concept: checks the plumbing, segments nothing."""

    def segment(self, frame):
        return [bytes(frame.width * frame.height) for _ in frame.names]


class GroundedSam2Backend:
    def __init__(self, args):
        missing = []
        for module in ("numpy", "PIL", "torch", "transformers", "sam2"):
            try:
                __import__(module)
            except ImportError:
                missing.append(module)
        if missing:
            log(
                "the grounded-sam2 backend needs numpy, pillow, torch, transformers and sam2; missing: "
                + ", ".join(missing)
                + ". Install them with `pip install torch transformers pillow numpy` and "
                "`pip install 'git+https://github.com/facebookresearch/sam2.git'`, "
                "or run with `--backend empty` to test the protocol only."
            )
            sys.exit(2)
        import numpy as np
        import torch
        from PIL import Image
        from sam2.sam2_image_predictor import SAM2ImagePredictor
        from transformers import AutoModelForZeroShotObjectDetection, AutoProcessor

        self.np, self.torch, self.Image = np, torch, Image
        self.args = args
        self.device = args.device if args.device != "auto" else ("cuda" if torch.cuda.is_available() else "cpu")
        log(f"loading {args.dino_model} and {args.sam2_model} on {self.device}")
        self.processor = AutoProcessor.from_pretrained(args.dino_model)
        self.detector = AutoModelForZeroShotObjectDetection.from_pretrained(args.dino_model).to(self.device)
        self.predictor = SAM2ImagePredictor.from_pretrained(args.sam2_model, device=self.device)
        self.previous_boxes = {}

    def _image(self, frame):
        np = self.np
        array = np.frombuffer(frame.pixels, dtype=np.uint8).reshape(frame.height, frame.width, frame.channels)
        if frame.channels == 1:
            array = np.repeat(array, 3, axis=2)
        array = np.ascontiguousarray(array[:, :, :3])
        scale = self.args.upscale
        image = self.Image.fromarray(array).resize((frame.width * scale, frame.height * scale), self.Image.BILINEAR)
        return image, scale

    def _detect(self, image, names):
        """Best box per concept name (in upscaled pixels), or None."""
        torch = self.torch
        text = ". ".join(name.lower() for name in names) + "."
        inputs = self.processor(images=image, text=text, return_tensors="pt").to(self.device)
        with torch.no_grad():
            outputs = self.detector(**inputs)
        sizes = [image.size[::-1]]
        try:
            result = self.processor.post_process_grounded_object_detection(
                outputs, inputs.input_ids, threshold=self.args.box_threshold,
                text_threshold=self.args.text_threshold, target_sizes=sizes)[0]
        except TypeError:  # transformers < 4.51 calls it box_threshold
            result = self.processor.post_process_grounded_object_detection(
                outputs, inputs.input_ids, box_threshold=self.args.box_threshold,
                text_threshold=self.args.text_threshold, target_sizes=sizes)[0]
        labels = result.get("text_labels", result.get("labels"))
        boxes = {}
        for name in names:
            best = None
            for score, box, label in zip(result["scores"].tolist(), result["boxes"].tolist(), labels):
                label = str(label).lower()
                if (label in name.lower() or name.lower() in label) and label and (best is None or score > best[0]):
                    best = (score, box)
            boxes[name] = None if best is None else best[1]
        return boxes

    def _mask_from_box(self, box):
        masks, _, _ = self.predictor.predict(box=self.np.array(box, dtype=self.np.float32), multimask_output=False)
        return masks[0] > 0.5

    def segment(self, frame):
        np = self.np
        image, scale = self._image(frame)
        image_array = np.asarray(image)
        if self.args.mode == "per-frame" or frame.new_track:
            boxes = self._detect(image, frame.names)
        else:
            boxes = {name: self.previous_boxes.get(name) for name in frame.names}
        with self.torch.inference_mode():
            self.predictor.set_image(image_array)
            result = []
            for name in frame.names:
                box = boxes.get(name)
                if box is None:
                    mask = np.zeros(image_array.shape[:2], dtype=bool)
                else:
                    mask = self._mask_from_box(box)
                small = mask.reshape(frame.height, scale, frame.width, scale).mean(axis=(1, 3)) >= 0.5
                result.append(small.astype(np.uint8).tobytes())
                self.previous_boxes[name] = _box_of(mask, self.args.box_margin)
        return result


def _box_of(mask, margin):
    """The mask's bounding box grown by `margin` (a fraction), or None when it is empty."""
    rows, cols = mask.any(axis=1), mask.any(axis=0)
    if not rows.any():
        return None
    y0, y1 = rows.nonzero()[0][[0, -1]]
    x0, x1 = cols.nonzero()[0][[0, -1]]
    grow_x, grow_y = margin * (x1 - x0 + 1), margin * (y1 - y0 + 1)
    height, width = mask.shape
    return [max(0.0, x0 - grow_x), max(0.0, y0 - grow_y), min(width - 1.0, x1 + grow_x), min(height - 1.0, y1 + grow_y)]


# --- main loop ------------------------------------------------------------------------------


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--backend", choices=["grounded-sam2", "empty"], default="grounded-sam2")
    parser.add_argument("--mode", choices=["track", "per-frame"], default="track")
    parser.add_argument("--device", default="auto", help="cuda, cpu or auto (default)")
    parser.add_argument("--dino-model", default="IDEA-Research/grounding-dino-tiny")
    parser.add_argument("--sam2-model", default="facebook/sam2.1-hiera-small")
    parser.add_argument("--box-threshold", type=float, default=0.35)
    parser.add_argument("--text-threshold", type=float, default=0.25)
    parser.add_argument("--upscale", type=int, default=4, help="integer upscaling of the 84x84 frames before detection")
    parser.add_argument("--box-margin", type=float, default=0.1, help="growth of the tracked box per frame, a fraction")
    return parser.parse_args(argv)


def main(argv):
    args = parse_args(argv)
    backend = EmptyBackend() if args.backend == "empty" else GroundedSam2Backend(args)
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    write_message(stdout, b"HELO", struct.pack("<I", PROTOCOL_VERSION))
    log(f"ready: backend {args.backend}, mode {args.mode}")
    while True:
        message = read_message(stdin)
        if message is None:
            log("stdin closed; exiting")
            return 0
        tag, payload = message
        if tag != b"FRAM":
            write_message(stdout, b"FAIL", f"unexpected message {tag!r}".encode())
            continue
        try:
            frame = Frame(payload)
        except (ValueError, struct.error, UnicodeDecodeError) as err:
            write_message(stdout, b"FAIL", f"bad FRAM message: {err}".encode())
            continue
        try:
            masks = backend.segment(frame)
        except Exception as err:  # report, stay up: the client decides what a failed frame means
            traceback.print_exc(file=sys.stderr)
            write_message(stdout, b"FAIL", f"segmentation failed: {err}".encode())
            continue
        write_message(stdout, b"MASK", encode_masks(frame.width, frame.height, masks))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
