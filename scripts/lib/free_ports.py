#!/usr/bin/env python3
"""Prints N free UDP ports on 127.0.0.1 (or the address given), space separated.

Why not port 0: a launcher that lets the kernel pick a port, closes it and passes the number to
a daemon races every other process that binds port 0 meanwhile, because the kernel hands out
those from the same ephemeral range. These ports are drawn at random from below that range
(net.ipv4.ip_local_port_range), where no port-0 bind lands, and each is checked free by binding
it. Usage: free_ports.py N [ADDRESS]
"""
import random
import socket
import sys


def ephemeral_low():
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def main():
    count = int(sys.argv[1])
    address = sys.argv[2] if len(sys.argv) > 2 else "127.0.0.1"
    high = ephemeral_low() - 1
    low = max(1024, high - 12000)
    held = []
    tries = 0
    while len(held) < count:
        tries += 1
        if tries > 2000 or high <= low:
            # A crowded or odd range: fall back to the kernel's choice.
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((address, 0))
            held.append(s)
            continue
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((address, random.randint(low, high)))
        except OSError:
            s.close()
            continue
        held.append(s)
    print(" ".join(str(s.getsockname()[1]) for s in held))


main()
