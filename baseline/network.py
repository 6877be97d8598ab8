"""The Robust MVD Baseline network (Schröppel et al. 2022, Sec. 4 and Appendix A).

Layout (module and parameter names) matches the published checkpoint exactly, so
`load_state_dict(torch.load("robustmvd_600k.pt"), strict=True)` works:

    encoder            siamese DispNet encoder to 1/8 (conv1 7x7/2, conv2 5x5/2, conv3 3x3/2)
    context_encoder    1x1 conv of the key features to 32 channels
    (correlation)      plane sweep over 256 inverse depths, no parameters (baseline.correlation)
    fusion_block       per-view weights from each correlation volume, softmax over views,
                       masked weighted average
    fusion_enc_block   DispNet cost-volume encoder 1/8 -> 1/64
    decoder            DispNet decoder: inverse depth and Laplace log-scale at 1/64 .. 1/2

Inputs are prepared by the caller: images/255 - 0.4 (N, 3, H, W) with H, W multiples of 64,
relative intrinsics (fx/W, cx/W, fy/H, cy/H; pixel corners at 0 and W), and keyview-relative
poses (4x4 key-camera -> view-camera).
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .correlation import planesweep_correlation

LOG_B_MIN, LOG_B_MAX = -10.0, 10.0


def conv(c_in: int, c_out: int, kernel_size: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel_size, stride=stride, padding=(kernel_size - 1) // 2),
        nn.LeakyReLU(0.2, inplace=True))


class PredictionHead(nn.Module):
    """Channel 0: inverse depth >= 0 (ReLU). Channel 1: log b squashed into [-10, 10]."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        rng = LOG_B_MAX - LOG_B_MIN
        invdepth = F.relu(x[:, :1])
        log_b = torch.sigmoid(x[:, 1:] * (4 / rng)) * rng + LOG_B_MIN
        return torch.cat([invdepth, log_b], 1)


def prediction(c_in: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, 2, 3, padding=1), PredictionHead())


def upconv(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.ConvTranspose2d(c_in, c_out, 4, stride=2, padding=1),
                         nn.LeakyReLU(0.2, inplace=True))


class Encoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1 = conv(3, 64, 7, 2)
        self.conv2 = conv(64, 128, 5, 2)
        self.conv3 = conv(128, 256, 3, 2)

    def forward(self, image):
        c1 = self.conv1(image)
        c2 = self.conv2(c1)
        c3 = self.conv3(c2)
        return {"conv1": c1, "conv2": c2}, c3


class ContextEncoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv_redir = conv(256, 32, 1, 1)

    def forward(self, feat):
        return self.conv_redir(feat)


class LearnedFusion(nn.Module):
    """Weights each source view's correlation volume per pixel, softmax over views."""

    def __init__(self, planes: int = 256):
        super().__init__()
        self.corr_to_view_weight = nn.Sequential(
            nn.Conv2d(planes, 128, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(128, 1, 1))

    def forward(self, corrs, masks):
        if len(corrs) == 1:
            return corrs[0], masks[0]
        logits = torch.stack([self.corr_to_view_weight(c) for c in corrs], 0)  # (V, N, 1, H, W)
        weights = torch.softmax(logits, 0) + 1e-9
        # masked weighted average, accumulated view by view (no V×S×H×W stacks)
        num = den = None
        for v, (corr, mask) in enumerate(zip(corrs, masks)):
            wm = weights[v] * mask
            num = corr * wm if num is None else num + corr * wm
            den = wm if den is None else den + wm
        fused_mask = (den != 0).to(den.dtype)
        return num / (den + 1e-9) * fused_mask, fused_mask


class CostVolumeEncoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv3_1 = conv(256 + 32, 256)
        self.conv4 = conv(256, 512, stride=2)
        self.conv4_1 = conv(512, 512)
        self.conv5 = conv(512, 512, stride=2)
        self.conv5_1 = conv(512, 512)
        self.conv6 = conv(512, 1024, stride=2)
        self.conv6_1 = conv(1024, 1024)

    def forward(self, corr, ctx):
        c3 = self.conv3_1(torch.cat([ctx, corr], 1))
        c4 = self.conv4_1(self.conv4(c3))
        c5 = self.conv5_1(self.conv5(c4))
        c6 = self.conv6_1(self.conv6(c5))
        return {"conv3_1": c3, "conv4_1": c4, "conv5_1": c5}, c6


class Decoder(nn.Module):
    # (skip connection, its channels) per refinement level, coarse to fine
    SKIPS = (("conv5_1", 512), ("conv4_1", 512), ("conv3_1", 256), ("conv2", 128), ("conv1", 64))

    def __init__(self):
        super().__init__()
        self.pred_0 = prediction(1024)
        c = 1024
        for level, (_, c_skip) in enumerate(self.SKIPS, start=1):
            setattr(self, f"deconv_{level}", upconv(c, c // 2))
            setattr(self, f"rfeat{level}", conv(c // 2 + c_skip + 2, c // 2))
            setattr(self, f"pred_{level}", prediction(c // 2))
            c //= 2

    def forward(self, feat, skips):
        preds = [self.pred_0(feat)]
        for level, (name, _) in enumerate(self.SKIPS, start=1):
            up = getattr(self, f"deconv_{level}")(feat)
            prev = F.interpolate(preds[-1], size=up.shape[-2:], mode="bilinear",
                                 align_corners=False).detach()
            feat = getattr(self, f"rfeat{level}")(torch.cat([skips[name], up, prev], 1))
            preds.append(getattr(self, f"pred_{level}")(feat))
        return preds


class RobustMVDNet(nn.Module):
    """Returns a dict: invdepths / invdepth_log_bs (lists over the six scales, coarse to fine,
    each (N, 1, h, w)), invdepth, invdepth_log_b (finest, half the input size), depth and
    depth_uncertainty (as the reference: 1/(invdepth + 1e-9), exp(log b)/(invdepth + 1e-9))."""

    def __init__(self, corr_mode: str = "windowed", corr_chunk: int = 16):
        super().__init__()
        self.encoder = Encoder()
        self.context_encoder = ContextEncoder()
        self.fusion_block = LearnedFusion()
        self.fusion_enc_block = CostVolumeEncoder()
        self.decoder = Decoder()
        self.corr_mode = corr_mode
        self.corr_chunk = corr_chunk
        self.init_weights()

    def init_weights(self):
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.kaiming_normal_(m.weight, a=0.2, nonlinearity="leaky_relu")
                nn.init.zeros_(m.bias)

    def forward(self, images, intrinsics, poses, keyview_idx: int = 0):
        """images, intrinsics, poses: lists over views of (N, 3, H, W), (N, 3, 3) relative,
        (N, 4, 4) key-camera -> view-camera."""
        sources = [i for i in range(len(images)) if i != keyview_idx]
        if not sources:
            raise ValueError("the network needs at least one source view besides the keyview")
        skips, feat_key = self.encoder(images[keyview_idx])
        feat_sources = [self.encoder(images[i])[1] for i in sources]
        ctx = self.context_encoder(feat_key)
        corrs, masks = planesweep_correlation(
            feat_key, intrinsics[keyview_idx], feat_sources, [intrinsics[i] for i in sources],
            [poses[i] for i in sources], mode=self.corr_mode, chunk=self.corr_chunk)
        del feat_sources
        fused, _ = self.fusion_block(corrs, masks)
        del corrs, masks
        enc_skips, enc = self.fusion_enc_block(fused, ctx)
        preds = self.decoder(enc, {**skips, **enc_skips})
        invdepths = [p[:, 0:1] for p in preds]
        log_bs = [p[:, 1:2] for p in preds]
        inv, log_b = invdepths[-1], log_bs[-1]
        return {
            "invdepths": invdepths,
            "invdepth_log_bs": log_bs,
            "invdepth": inv,
            "invdepth_log_b": log_b,
            "depth": 1 / (inv + 1e-9),
            "depth_uncertainty": torch.exp(log_b) / (inv + 1e-9),
        }
