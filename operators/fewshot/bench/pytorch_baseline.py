"""The PyTorch side of `gasflow bench fewshot --pytorch PYTHON`: the same U-Net, loss and
Reptile loop as gasflow's, timed the same way, so the benchmark's ratio is measured in one run
on one machine. Prints one JSON object on stdout.

Model: milesial U-Net (DoubleConv = (3x3 conv without bias, BatchNorm, ReLU) x 2, max-pool
downsampling, 2x2 stride-2 transposed-convolution upsampling, concatenation, 1x1 output), in
training mode throughout (BatchNorm on batch statistics, as the paper's code). Loss: mean BCE
with logits + Dice. Inner optimiser: Adam (lr 3e-4, betas (0, 0.999), weight decay 1e-7),
carried across tasks. Data: random images and masks (timing only).

Usage: python pytorch_baseline.py [--base-width 16] [--sizes 64,128,182] [--steps 5]
       [--size 128] [--predict-size 360] [--threads N]
"""

import argparse
import json
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


def double_conv(cin, cout):
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class UNet(nn.Module):
    def __init__(self, base=64, depth=4, cin=3):
        super().__init__()
        w = [base << i for i in range(depth + 1)]
        self.inc = double_conv(cin, w[0])
        self.downs = nn.ModuleList(double_conv(w[i - 1], w[i]) for i in range(1, depth + 1))
        self.ups = nn.ModuleList(
            nn.ConvTranspose2d(w[i], w[i - 1], 2, stride=2) for i in range(depth, 0, -1)
        )
        self.up_convs = nn.ModuleList(
            double_conv(2 * w[i - 1], w[i - 1]) for i in range(depth, 0, -1)
        )
        self.outc = nn.Conv2d(w[0], 1, 1)

    def forward(self, x):
        x = self.inc(x)
        skips = []
        for down in self.downs:
            skips.append(x)
            x = down(F.max_pool2d(x, 2))
        for up, conv in zip(self.ups, self.up_convs):
            skip = skips.pop()
            x = up(x)
            dy, dx = skip.shape[2] - x.shape[2], skip.shape[3] - x.shape[3]
            x = F.pad(x, [dx // 2, dx - dx // 2, dy // 2, dy - dy // 2])
            x = conv(torch.cat([skip, x], dim=1))
        return self.outc(x)


def loss_fn(logits, target):
    bce = F.binary_cross_entropy_with_logits(logits, target)
    p = torch.sigmoid(logits)
    dice = 1 - (2 * (p * target).sum() + 1) / (p.sum() + target.sum() + 1)
    return bce + dice


def inner_loop(model, opt, images, masks, steps, batch, gen):
    for _ in range(steps):
        idx = torch.randint(0, images.shape[0], (batch,), generator=gen)
        opt.zero_grad(set_to_none=True)
        loss = loss_fn(model(images[idx]), masks[idx])
        loss.backward()
        opt.step()
    return loss.item()


def peak_growth(f):
    """Runs f; returns (its result, how far the resident set grew above its size before f, MiB),
    the same measure as gasflow's side (Linux: VmHWM after resetting it through clear_refs)."""

    def status_kib(key):
        with open("/proc/self/status") as status:
            line = next(l for l in status if l.startswith(key))
        return float(line.split()[1])

    try:
        with open("/proc/self/clear_refs", "w") as clear:
            clear.write("5")
        before = status_kib("VmRSS:")
    except OSError:
        return f(), None
    out = f()
    return out, max(status_kib("VmHWM:") - before, 0.0) / 1024.0


def random_task(s, n=12):
    return torch.rand(n, 3, s, s), (torch.rand(n, 1, s, s) > 0.5).float()


def new_model_and_opt(base):
    model = UNet(base)
    opt = torch.optim.Adam(model.parameters(), lr=3e-4, betas=(0.0, 0.999), weight_decay=1e-7)
    return model, opt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--base-width", type=int, default=16)
    ap.add_argument("--sizes", default="64,128,182", help="training-step rows, comma-separated")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--size", type=int, default=128, help="meta-iteration and adaptation size")
    ap.add_argument("--predict-size", type=int, default=360)
    ap.add_argument("--threads", type=int, default=0, help="0: PyTorch's default")
    args = ap.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)

    steps = []
    for s in (int(v) for v in args.sizes.split(",")):
        model, opt = new_model_and_opt(args.base_width)
        images, masks = random_task(s, 10)
        _, peak = peak_growth(lambda: inner_loop(model, opt, images, masks, 1, 5, gen))
        t = time.perf_counter()
        inner_loop(model, opt, images, masks, args.steps, 5, gen)
        steps.append(
            {"size": s, "step_s": (time.perf_counter() - t) / max(args.steps, 1), "peak_mib": peak}
        )

    s = args.size
    tasks = [random_task(s) for _ in range(5)]
    model, opt = new_model_and_opt(args.base_width)

    def meta_iteration():
        theta = {k: v.detach().clone() for k, v in model.state_dict().items()}
        delta = {k: torch.zeros_like(v) for k, v in theta.items() if v.is_floating_point()}
        for images_t, masks_t in tasks:
            model.load_state_dict(theta)
            inner_loop(model, opt, images_t[:10], masks_t[:10], 5, 5, gen)
            for k, v in model.state_dict().items():
                if k in delta:
                    delta[k] += v - theta[k]
        model.load_state_dict(
            {k: (v + delta[k] / len(tasks)) if k in delta else v for k, v in theta.items()}
        )

    meta_iteration()  # warm-up
    t = time.perf_counter()
    meta_iteration()
    meta_iteration_s = time.perf_counter() - t

    images, masks = tasks[0][0][:10], tasks[0][1][:10]
    t = time.perf_counter()
    inner_loop(model, opt, images, masks, 60, 5, gen)
    with torch.no_grad():
        (torch.sigmoid(model(tasks[0][0][10:12])) > 0.5).float().sum().item()
    adaptation_s = time.perf_counter() - t

    # One frame, resized to the test size as gasflow does, in training mode (batch statistics).
    frame = torch.rand(1, 3, args.predict_size, args.predict_size)
    with torch.no_grad():
        model(frame)  # warm-up
        t = time.perf_counter()
        (torch.sigmoid(model(frame)) > 0.5).float().sum().item()
        predict_s = time.perf_counter() - t

    print(
        json.dumps(
            {
                "torch": torch.__version__,
                "threads": torch.get_num_threads(),
                "steps": steps,
                "meta_iteration_s": meta_iteration_s,
                "adaptation_s": adaptation_s,
                "predict_s": predict_s,
            }
        )
    )


if __name__ == "__main__":
    main()
