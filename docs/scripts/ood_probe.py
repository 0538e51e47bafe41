"""Out-of-distribution probe: does a learnt score separate real frames from unseen synthetic ones?
An experiment run by hand, not a stage (docs/kitti.md, "Out of the training domain").

  python docs/scripts/ood_probe.py MODEL TRAIN_STORES HELD_STORE OTHER_STORES
  (comma-separated feature stores; e.g. the synthetic fold-06 model, data/features/05.zarr,00.zarr,
   data/features/06.zarr and a real leave-one-out run's 13a.zarr,13b.zarr,09.zarr,04.zarr)

Per frame at scale 0.25: the mean and standard deviation over the image of each channel of the
encoder's last layer (512 numbers; "deep") and the mean of each normalised input channel
("input"); a Gaussian fitted to the training sequences' training frames (all but each sequence's
last train.val_fraction = 0.1) with the covariance shrunk towards its mean variance; printed: the
Mahalanobis distance's median over those frames and over the validation frames (with their
maximum, the threshold a frame-level test would use), and for the held-out and other stores the
median, range and the share of frames beyond 1 and 1.5 times that threshold."""
import sys, numpy as np, torch, zarr
from pathlib import Path

from meshedup.learn.predict import Predictor
torch.set_num_threads(2)
def frames(path, sc='s0.25'):
    g = zarr.open_group(f'{path}/{sc}', mode='r')
    return g['features'], list(g['features'].attrs['channels'])
def emb(p, path, sc='s0.25'):
    arr, ch = frames(path, sc)
    out = []; inp = []
    for s in range(0, arr.shape[0], 4):
        f = np.asarray(arr[s:s+4])
        x, (h, w), _ = p.input_tensor(f, ch)
        m = p.model
        with torch.inference_mode():
            t = torch.from_numpy(np.ascontiguousarray(x))
            s2 = m.relu(m.bn1(m.conv1(t))); s4 = m.layer1(m.maxpool(s2)); s8 = m.layer2(s4); s16 = m.layer3(s8); y = m.layer4(s16)
            out.append(torch.cat([y.mean((2, 3)), y.std((2, 3))], 1).numpy())
        inp.append(x[:, :, :h, :w].reshape(x.shape[0], x.shape[1], -1).mean(2))
    return np.concatenate(out).astype(np.float64), np.concatenate(inp).astype(np.float64)
def fit(X, shrink=0.1):
    mu = X.mean(0); C = np.cov(X, rowvar=False)
    C = (1 - shrink) * C + shrink * np.trace(C) / C.shape[0] * np.eye(C.shape[0])
    return mu, np.linalg.inv(C)
def dist(X, mu, P):
    d = X - mu; return np.sqrt(np.einsum('ij,jk,ik->i', d, P, d))
model, train, held, real = sys.argv[1], sys.argv[2].split(','), sys.argv[3], sys.argv[4].split(',')
p = Predictor.load(Path(model))
E = {s: emb(p, s) for s in train + [held] + real}
for kind in (0, 1):
    tr = []; va = []
    for s in train:
        X = E[s][kind]; n = len(X); nv = max(1, int(round(0.1 * n)))
        tr.append(X[:n - nv]); va.append(X[n - nv:])
    tr = np.concatenate(tr); va = np.concatenate(va)
    for shrink in (0.1, 0.5):
        mu, P = fit(tr, shrink)
        dv = dist(va, mu, P); thr = dv.max()
        print(f"{'deep' if kind == 0 else 'input'} dim {tr.shape[1]} shrink {shrink}: train med {np.median(dist(tr, mu, P)):.2f}, val med {np.median(dv):.2f} max {thr:.2f}")
        for s in [held] + real:
            d = dist(E[s][kind], mu, P)
            print(f"   {Path(s).name}: med {np.median(d):.2f} min {d.min():.2f} max {d.max():.2f} share>valmax {np.mean(d > thr):.2f} share>1.5valmax {np.mean(d > 1.5*thr):.2f}")
