#!/usr/bin/env python3
"""Checks generated scenes against graspnetAPI's readers, re-typed: np.load of the npy/npz files,
scipy.io.loadmat of meta/*.mat, ElementTree of annotations/*.xml (positional children), and
loadGrasp(format="6d") decoding compared with the Rust decoder's output.

Usage (numpy + scipy needed):
  cargo run -p gasflow-datasets --example dump_grasps -- ROOT FRAME THRESH rust_grasps.npy
  python3 datasets/scripts/verify_graspnetapi.py ROOT FRAME THRESH rust_grasps.npy
"""
import sys, numpy as np, scipy.io as sio, xml.etree.ElementTree as ET
root, frame, thresh = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
sd = f'{root}/scenes/scene_0000'; cd = f'{sd}/kinect'
ids = [int(l) for l in open(f'{sd}/object_id_list.txt').read().split()]
camK = np.load(f'{cd}/camK.npy'); cp = np.load(f'{cd}/camera_poses.npy'); al = np.load(f'{cd}/cam0_wrt_table.npy')
print('camK', camK.shape, camK.dtype, 'poses', cp.shape, 'align', al.shape)
meta = sio.loadmat(f'{cd}/meta/{frame:04d}.mat')
print('meta', meta['poses'].shape, meta['poses'].dtype, meta['cls_indexes'], meta['cls_indexes'].dtype, meta['factor_depth'])

def quat2mat(q):
    w,x,y,z = q; n = w*w+x*x+y*y+z*z; s = 2.0/n
    X,Y,Z = x*s,y*s,z*s; wX,wY,wZ = w*X,w*Y,w*Z; xX,xY,xZ = x*X,x*Y,x*Z; yY,yZ,zZ = y*Y,y*Z,z*Z
    return np.array([[1-(yY+zZ), xY-wZ, xZ+wY],[xY+wZ, 1-(xX+zZ), yZ-wX],[xZ-wY, yZ+wX, 1-(xX+yY)]])
top = ET.parse(f'{cd}/annotations/{frame:04d}.xml').getroot()
obj_list, pose_list = [], []
for i in range(len(top)):
    oid = int(top[i][0].text); t = [float(v) for v in top[i][3].text.split()]; q = [float(v) for v in top[i][4].text.split()]
    m = np.eye(4); m[:3,:3] = quat2mat(q); m[:3,3] = t
    obj_list.append(oid); pose_list.append(m)
    mp = np.eye(4); mp[:3,:4] = meta['poses'][:,:,i]
    assert np.abs(mp - m).max() < 1e-5, (mp, m)
coll = np.load(f'{root}/collision_label/scene_0000/collision_labels.npz')
collision_dump = [coll['arr_{}'.format(j)] for j in range(len(coll))]
def generate_views(N, phi=(np.sqrt(5)-1)/2):
    idxs = np.arange(N, dtype=np.float32); Z = (2*idxs+1)/N - 1
    X = np.sqrt(1-Z**2)*np.cos(2*idxs*np.pi*phi); Y = np.sqrt(1-Z**2)*np.sin(2*idxs*np.pi*phi)
    return np.stack([X,Y,Z], axis=1)
def batch_viewpoint_params_to_matrix(batch_towards, batch_angle):
    axis_x = batch_towards; ones = np.ones(axis_x.shape[0], dtype=axis_x.dtype); zeros = np.zeros(axis_x.shape[0], dtype=axis_x.dtype)
    axis_y = np.stack([-axis_x[:,1], axis_x[:,0], zeros], axis=-1)
    mask_y = (np.linalg.norm(axis_y, axis=-1) == 0); axis_y[mask_y] = np.array([0,1,0])
    axis_x = axis_x / np.linalg.norm(axis_x, axis=-1, keepdims=True); axis_y = axis_y / np.linalg.norm(axis_y, axis=-1, keepdims=True)
    axis_z = np.cross(axis_x, axis_y); sin = np.sin(batch_angle); cos = np.cos(batch_angle)
    R1 = np.stack([ones, zeros, zeros, zeros, cos, -sin, zeros, sin, cos], axis=-1).reshape([-1,3,3])
    R2 = np.stack([axis_x, axis_y, axis_z], axis=-1)
    return np.matmul(R2, R1)
template_views = generate_views(300)[np.newaxis, :, np.newaxis, np.newaxis, :]
out = []
for i, (obj_idx, trans) in enumerate(zip(obj_list, pose_list)):
    lab = np.load(f'{root}/grasp_label/{obj_idx:03d}_labels.npz')
    assert set(lab.files) == {'points','offsets','collision','scores'}, lab.files
    sampled_points, offsets, fric_coefs = lab['points'].astype(np.float32), lab['offsets'].astype(np.float32), lab['scores'].astype(np.float32)
    collision = collision_dump[ids.index(obj_idx)]
    num_points = sampled_points.shape[0]
    target_points = np.tile(sampled_points[:, np.newaxis, np.newaxis, np.newaxis, :], [1, 300, 12, 4, 1])
    views = np.tile(template_views, [num_points, 1, 12, 4, 1])
    angles, depths, widths = offsets[..., 0], offsets[..., 1], offsets[..., 2]
    mask1 = ((fric_coefs <= thresh) & (fric_coefs > 0) & ~collision)
    target_points = target_points[mask1]
    target_points = (trans[:3,:3] @ target_points.T).T + trans[:3,3]
    views = views[mask1]; angles = angles[mask1]; depths = depths[mask1]; widths = widths[mask1]; fc = fric_coefs[mask1]
    Rs = batch_viewpoint_params_to_matrix(-views, angles); Rs = np.matmul(trans[np.newaxis, :3, :3], Rs)
    n = widths.shape[0]
    arr = np.hstack([(1.1 - fc).reshape(-1,1), widths.reshape(-1,1), 0.02*np.ones((n,1)), depths.reshape(-1,1), Rs.reshape((-1,9)), target_points, obj_idx*np.ones((n,1))]).astype(np.float32)
    out.append(arr)
g = np.concatenate(out)
r = np.load(sys.argv[4])
print('python grasps', g.shape, 'rust grasps', r.shape)
assert g.shape == r.shape
print('max abs diff', np.abs(g - r).max())
assert np.abs(g - r).max() < 1e-4
print('OK: graspnetAPI-style decoding equals the Rust decoder')
