"""An x86-64 ELF relocatable object (numba's machine code for one kernel) loaded into this process without LLVM.

Why. Loading a kernel's object file with llvmlite's MCJIT costs about 0.05 s per process before the first step:
importing ``llvmlite.binding`` (its shared library and some 700 ctypes prototypes) and one JIT engine per object.
The objects numba writes for the host are simple: the large code model, so every reference is an absolute 64-bit
address (``R_X86_64_64``) or a 64-bit PC-relative one (``R_X86_64_PC64``); no GOT, no PLT, no thread-local data, no
constructors; numba's environment pointers are common symbols. Placing their sections and patching those addresses
is what a static linker does, in a few dozen lines.

What is done. The object's allocated sections are copied into fresh anonymous memory (``mmap``), each at its
alignment: the read-only and executable ones in one mapping, made read + execute after relocation (never writable and
executable at once), the writable ones in another. Symbols the object defines are their section's address plus
their value; the ones it does not define come from ``resolve(name)`` (the bench's map of numba's C helpers, then the
process's own symbols: libc, libm, the Python C API), as MCJIT finds them. The unwind tables (``.eh_frame``) are not
loaded: nothing unwinds through the kernels (numba returns errors as status codes), and MCJIT's registration of them
only serves a debugger.

What is refused. Anything else raises :class:`Unsupported` and the caller loads the object with llvmlite instead: a
file that is not a 64-bit little-endian x86-64 relocatable object, REL (not RELA) relocations, other relocation
types, thread-local symbols, constructors, an undefined symbol nobody defines; the memory of an object refused
while it was being placed is unmapped at once. A loaded object's memory is never unmapped: a loaded kernel lives as
long as the process (a daemon thread may run one while the interpreter exits).
"""

import ctypes
import mmap
import struct

_EHDR = struct.Struct("<16sHHIQQQIHHHHHH")
_SHDR = struct.Struct("<IIQQQQIIQQ")
_SYM = struct.Struct("<IBBHQQ")
_RELA = struct.Struct("<QQq")
_U64, _I32 = struct.Struct("<Q"), struct.Struct("<i")

ET_REL, EM_X86_64 = 1, 62
SHT_SYMTAB, SHT_RELA, SHT_NOBITS, SHT_REL, SHT_X86_64_UNWIND = 2, 4, 8, 9, 0x70000001
SHF_WRITE, SHF_ALLOC, SHF_TLS = 0x1, 0x2, 0x400
SHN_UNDEF, SHN_LORESERVE, SHN_ABS, SHN_COMMON = 0, 0xFF00, 0xFFF1, 0xFFF2
STT_SECTION, STT_TLS = 3, 6
R_X86_64_NONE, R_X86_64_64, R_X86_64_PC32, R_X86_64_PLT32, R_X86_64_PC64 = 0, 1, 2, 4, 24
_REFUSED_SECTIONS = (".init_array", ".fini_array", ".ctors", ".dtors", ".preinit_array")


class Unsupported(Exception):
    """The object uses something this loader does not do; load it with llvmlite instead."""


class _Section:
    def __init__(self, name, fields):
        self.name = name
        (_, self.type, self.flags, _, self.offset, self.size, self.link, self.info, align, _) = fields
        self.align = max(align, 1)
        self.address = None        # where it is placed, once it is


def load(obj, resolve, wanted=None):
    """Place ``obj`` (the bytes of an ELF relocatable object) in executable memory; returns the address of each
    global symbol it defines (of those named in ``wanted`` only, unless it is None), by name. ``resolve(name)``: the
    address of a symbol the object uses but does not define, or None. A damaged object (a table that runs past its
    end, a name that is not text) is Unsupported."""
    try:
        return _load(obj, resolve, wanted)
    except (struct.error, IndexError, ValueError) as exc:
        raise Unsupported(f"a damaged object: {exc}") from exc


def _load(obj, resolve, wanted):
    sections = _sections(obj)
    entries = _symbol_entries(obj, sections)
    placed = [s for s in sections if _is_loaded(s)]
    images = {False: bytearray(), True: bytearray()}          # by writable: the read-only+executable, the writable
    for s in placed:
        data = bytes(s.size) if s.type == SHT_NOBITS else obj[s.offset:s.offset + s.size]
        if len(data) != s.size:
            raise Unsupported(f"section {s.name} runs past the end of the object")
        s.offset_in_image = _append(images[bool(s.flags & SHF_WRITE)], s.align, data)
    commons = {k: _append(images[True], max(align, 1), bytes(size))        # zeroed, as a linker's .bss
               for k, (_, _, shndx, align, size) in enumerate(entries) if shndx == SHN_COMMON}
    base = {}
    try:
        for writable, image in images.items():
            base[writable] = _allocate(len(image))
        for s in placed:
            s.address = base[bool(s.flags & SHF_WRITE)] + s.offset_in_image
        symbols, defined = _symbols(obj, entries, sections, resolve, {k: base[True] + at for k, at in commons.items()},
                                    wanted)
        for rela in sections:
            if rela.type == SHT_REL and _is_loaded(sections[rela.info]):
                raise Unsupported(f"REL relocations in {rela.name}")
            if rela.type == SHT_RELA and _is_loaded(sections[rela.info]):
                target = sections[rela.info]
                _relocate(obj, rela, target, images[bool(target.flags & SHF_WRITE)], symbols)
        for writable, address in base.items():
            image = images[writable]
            if image:
                ctypes.memmove(address, (ctypes.c_char * len(image)).from_buffer(image), len(image))
        _protect(base[False], len(images[False]), mmap.PROT_READ | mmap.PROT_EXEC)
    except BaseException:
        for writable, address in base.items():        # refused before anything ran in it: given back at once
            _release(address, len(images[writable]))
        raise
    return defined


def _append(image, align, data):
    """Append ``data`` to ``image`` at the next multiple of ``align``; returns where it starts."""
    image.extend(bytes(-len(image) % align))
    at = len(image)
    image.extend(data)
    return at


def _sections(obj):
    if len(obj) < _EHDR.size or obj[:4] != b"\x7fELF":
        raise Unsupported("not an ELF file")
    ident, e_type, machine, _, _, _, shoff, _, _, _, _, shentsize, shnum, shstrndx = _EHDR.unpack_from(obj)
    if ident[4] != 2 or ident[5] != 1 or e_type != ET_REL or machine != EM_X86_64:
        raise Unsupported("not a 64-bit little-endian x86-64 relocatable object")
    if shentsize != _SHDR.size or shnum == 0 or shstrndx >= shnum:
        raise Unsupported("section headers of an unexpected form")
    fields = [_SHDR.unpack_from(obj, shoff + k * shentsize) for k in range(shnum)]
    names_at = fields[shstrndx][4]
    sections = [_Section(_string(obj, names_at + f[0]), f) for f in fields]
    for s in sections:
        if s.flags & SHF_ALLOC and (s.flags & SHF_TLS or s.name.startswith(_REFUSED_SECTIONS)):
            raise Unsupported(f"section {s.name}")
    return sections


def _is_loaded(s):
    return bool(s.flags & SHF_ALLOC) and s.size > 0 and s.type != SHT_X86_64_UNWIND and s.name != ".eh_frame"


def _string(obj, at):
    return obj[at:obj.index(b"\0", at)].decode()


def _symbol_entries(obj, sections):
    """(the file offset of its name or None, info, section index, value, size) of every symbol table entry. Names are
    read when needed (:func:`_string`): an object names a few hundred symbols and a load needs a few dozen."""
    table = next((s for s in sections if s.type == SHT_SYMTAB), None)
    if table is None:
        raise Unsupported("no symbol table")
    names_at = sections[table.link].offset
    rows = obj[table.offset:table.offset + table.size // _SYM.size * _SYM.size]
    if len(rows) != table.size // _SYM.size * _SYM.size:
        raise ValueError("the symbol table runs past the end of the object")
    return [(names_at + st_name if st_name else None, info, shndx, value, size)
            for st_name, info, _, shndx, value, size in _SYM.iter_unpack(rows)]


def _symbols(obj, entries, sections, resolve, commons, wanted=None):
    """(the address of every symbol table entry, {name: address} of the global symbols the object defines, those
    in ``wanted`` only unless it is None). ``commons``: the addresses given to the common symbols, by entry."""
    addresses, defined = [], {}
    for k, (name_at, info, shndx, value, _) in enumerate(entries):
        kind = info & 0xF
        if kind == STT_TLS:
            raise Unsupported(f"thread-local symbol {_name(obj, name_at)!r}")
        if shndx == SHN_UNDEF:
            name = _name(obj, name_at)
            address = resolve(name) if name else 0
            if address is None:
                raise Unsupported(f"undefined symbol {name!r}")
        elif shndx == SHN_COMMON:
            address = commons[k]
        elif shndx == SHN_ABS:
            address = value
        elif shndx >= SHN_LORESERVE:
            raise Unsupported(f"symbol {_name(obj, name_at)!r} in special section {shndx:#x}")
        else:
            base = sections[shndx].address
            address = None if base is None else base + value      # None: in a section not loaded (.eh_frame)
        if address is not None and shndx != SHN_UNDEF and info >> 4 != 0 and kind != STT_SECTION and name_at:
            name = _string(obj, name_at)
            if wanted is None or name in wanted:
                defined[name] = address
        addresses.append(address)
    return addresses, defined


def _name(obj, at):
    return "" if at is None else _string(obj, at)


def _relocate(obj, rela, target, image, symbols):
    at = target.offset_in_image
    rows = obj[rela.offset:rela.offset + rela.size // _RELA.size * _RELA.size]
    if len(rows) != rela.size // _RELA.size * _RELA.size:
        raise ValueError(f"the relocations of {target.name} run past the end of the object")
    for offset, info, addend in _RELA.iter_unpack(rows):
        kind, symbol = info & 0xFFFFFFFF, info >> 32
        if kind == R_X86_64_NONE:
            continue
        if offset + (4 if kind in (R_X86_64_PC32, R_X86_64_PLT32) else 8) > target.size:
            raise Unsupported(f"a relocation past the end of {target.name}")
        s = symbols[symbol]
        if s is None:
            raise Unsupported(f"a relocation in {target.name} against a section that is not loaded")
        if kind == R_X86_64_64:
            _U64.pack_into(image, at + offset, (s + addend) & 0xFFFFFFFFFFFFFFFF)
        elif kind == R_X86_64_PC64:
            _U64.pack_into(image, at + offset, (s + addend - target.address - offset) & 0xFFFFFFFFFFFFFFFF)
        elif kind in (R_X86_64_PC32, R_X86_64_PLT32):
            value = s + addend - target.address - offset
            if not -2 ** 31 <= value < 2 ** 31:
                raise Unsupported(f"a 32-bit PC-relative relocation out of range in {target.name}")
            _I32.pack_into(image, at + offset, value)
        else:
            raise Unsupported(f"relocation type {kind} in {target.name}")


def _allocate(size):
    """The address of fresh anonymous read-write memory of at least ``size`` bytes, from libc's ``mmap``. A loaded
    object's memory is never unmapped (a Python ``mmap`` object would unmap it when collected, at the latest at the
    interpreter's exit, while a daemon thread may still be running a kernel in it); only an object refused while it
    was being placed gives its memory back (:func:`_release`)."""
    libc = _libc()
    address = libc.mmap(None, max(size, 1), mmap.PROT_READ | mmap.PROT_WRITE, mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS,
                        -1, 0)
    if address in (None, ctypes.c_void_p(-1).value):
        raise Unsupported(f"mmap: {ctypes.get_errno()}")
    return address


def _release(address, size):
    """Unmap what :func:`_allocate` returned for ``size`` bytes; returns munmap's status (0: done)."""
    return _libc().munmap(address, max(size, 1))


def _protect(address, size, prot):
    if _libc().mprotect(address, max(size, 1), prot) != 0:
        raise Unsupported(f"mprotect: {ctypes.get_errno()}")


def process_symbol(name):
    """The address of ``name`` among the symbols this process has loaded (``dlsym`` on the whole process, as MCJIT
    looks them up), or None."""
    try:
        return ctypes.cast(_libc()[name], ctypes.c_void_p).value
    except AttributeError:
        return None


def _libc():
    """The process's own symbols (``dlopen(NULL)``), with mmap's and mprotect's argument types."""
    if not _LIBC:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.mmap.restype = ctypes.c_void_p
        libc.mmap.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                              ctypes.c_long)
        libc.mprotect.argtypes = (ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int)
        libc.munmap.argtypes = (ctypes.c_void_p, ctypes.c_size_t)
        _LIBC.append(libc)
    return _LIBC[0]


_LIBC = []
