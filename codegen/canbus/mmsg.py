"""Batched raw CAN I/O for the plant node: ``sendmmsg`` / ``recvmmsg`` through ctypes.

Python's socket module moves one frame per system call. Under user-mode-linux a system call costs
about 70 us (the guest kernel runs its processes under ptrace), so a cycle that sends four frames
and receives two would spend most of its time in calls. :class:`BatchSocket` is one raw CAN
socket bound to every interface (ifindex 0) with CAN FD frames enabled: one ``sendmmsg`` puts a
cycle's frames on several buses, each frame addressed to its interface, in order; one
``recvmmsg`` takes every frame already queued.
"""

from __future__ import annotations

import ctypes
import errno
import os
import socket
import struct

CAN_MTU = 16
CANFD_MTU = 72
MSG_WAITFORONE = 0x10000
CAN_SFF_MASK = 0x7FF
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000


class _Iovec(ctypes.Structure):
    _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]


class _Msghdr(ctypes.Structure):
    _fields_ = [("msg_name", ctypes.c_void_p), ("msg_namelen", ctypes.c_uint32),
                ("msg_iov", ctypes.c_void_p), ("msg_iovlen", ctypes.c_size_t),
                ("msg_control", ctypes.c_void_p), ("msg_controllen", ctypes.c_size_t),
                ("msg_flags", ctypes.c_int)]


class _Mmsghdr(ctypes.Structure):
    _fields_ = [("msg_hdr", _Msghdr), ("msg_len", ctypes.c_uint)]


class _SockaddrCan(ctypes.Structure):
    # struct sockaddr_can: family, ifindex, then the 16-byte can_addr union (unused by CAN_RAW)
    _fields_ = [("can_family", ctypes.c_ushort), ("can_ifindex", ctypes.c_int),
                ("can_addr", ctypes.c_uint8 * 16)]


_libc = None


def _lib():
    global _libc
    if _libc is None:
        lib = ctypes.CDLL(None, use_errno=True)
        lib.sendmmsg.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int]
        lib.recvmmsg.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]
        _libc = lib
    return _libc


class BatchSocket:
    """A raw CAN socket on every interface that sends and receives frames in batches.

    Parameters
    ----------
    rx_ids : standard (11-bit) IDs to receive; every other frame is filtered out by the kernel.
    timeout_s : s, bound of a blocking :meth:`recv` (SO_RCVTIMEO).
    max_batch : most frames per call.

    Frames are the kernel's byte layout: ``struct can_frame`` (16 bytes) or ``struct canfd_frame``
    (72 bytes), e.g. from :func:`canfd_frame` or python-can's ``build_can_frame``.
    """

    def __init__(self, rx_ids, timeout_s: float, max_batch: int = 16):
        self.sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        self.sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FD_FRAMES, 1)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        mask = CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG
        filt = b"".join(struct.pack("=II", i, mask) for i in rx_ids)
        self.sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, filt)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                             struct.pack("ll", int(timeout_s), int((timeout_s % 1) * 1e6)))
        self.sock.bind(("",))        # empty name: ifindex 0, every CAN interface
        self.fd = self.sock.fileno()
        self.max = max_batch
        self.mem = bytearray(CANFD_MTU * max_batch)
        self._cmem = (ctypes.c_uint8 * len(self.mem)).from_buffer(self.mem)
        base = ctypes.addressof(self._cmem)
        self._iov = (_Iovec * max_batch)()
        self._addr = (_SockaddrCan * max_batch)()
        self._msg = (_Mmsghdr * max_batch)()
        for i in range(max_batch):
            self._iov[i].iov_base = base + CANFD_MTU * i
            self._iov[i].iov_len = CANFD_MTU
            self._addr[i].can_family = socket.AF_CAN
            h = self._msg[i].msg_hdr
            h.msg_iov = ctypes.addressof(self._iov[i])
            h.msg_iovlen = 1
            h.msg_name = ctypes.addressof(self._addr[i])
            h.msg_namelen = ctypes.sizeof(_SockaddrCan)
        self._msg_addr = ctypes.addressof(self._msg)
        self._lib = _lib()

    def send(self, frames) -> None:
        """Send ``frames`` = [(ifindex, frame bytes)] in one system call (more if the kernel takes
        fewer); OSError on failure."""
        n = len(frames)
        if n > self.max:
            raise ValueError(f"at most {self.max} frames per batch, got {n}")
        mem = self.mem
        for i, (ifindex, fr) in enumerate(frames):
            off = CANFD_MTU * i
            mem[off:off + len(fr)] = fr
            self._iov[i].iov_len = len(fr)
            self._addr[i].can_ifindex = ifindex
        done = 0
        while done < n:
            r = self._lib.sendmmsg(self.fd, self._msg_addr + done * ctypes.sizeof(_Mmsghdr), n - done, 0)
            if r < 0:
                e = ctypes.get_errno()
                if e in (errno.EINTR, errno.ENOBUFS):
                    continue
                raise OSError(e, f"sendmmsg: {os.strerror(e)}")
            done += r

    def recv(self) -> list[tuple[int, int, bytes]]:
        """Wait for one frame (at most the timeout), then take every frame already queued.

        Returns [(ifindex, can_id, frame bytes)], empty on timeout."""
        n = self.max
        for i in range(n):
            self._iov[i].iov_len = CANFD_MTU
            self._msg[i].msg_hdr.msg_namelen = ctypes.sizeof(_SockaddrCan)
        while True:
            r = self._lib.recvmmsg(self.fd, self._msg_addr, n, MSG_WAITFORONE, None)
            if r >= 0:
                break
            e = ctypes.get_errno()
            if e == errno.EINTR:
                continue
            if e in (errno.EAGAIN, errno.EWOULDBLOCK):
                return []
            raise OSError(e, f"recvmmsg: {os.strerror(e)}")
        out = []
        mem = self.mem
        for i in range(r):
            off = CANFD_MTU * i
            size = self._msg[i].msg_len
            fr = bytes(mem[off:off + size])
            out.append((self._addr[i].can_ifindex, struct.unpack_from("=I", fr)[0], fr))
        return out

    def close(self) -> None:
        self.sock.close()


def canfd_frame(can_id: int, data: bytes) -> bytes:
    """``struct canfd_frame`` bytes (72) of a standard-ID CAN FD frame with ``data`` (<= 64 bytes)."""
    return struct.pack("=IBBBB64s", can_id, len(data), 0, 0, 0, data)
