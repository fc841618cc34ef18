//! The last error of the calling thread, in a fixed buffer: setting it never allocates, so
//! an error on the real-time path (a bus failure, a call out of order) costs no heap.

use core::cell::RefCell;
use core::ffi::c_char;
use core::fmt::Write;

/// Bytes of the last-error text, NUL included; longer messages are cut.
const CAPACITY: usize = 1024;

struct Buffer {
    bytes: [u8; CAPACITY],
    len: usize,
}

impl Write for Buffer {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let room = CAPACITY - 1 - self.len;
        let mut n = s.len().min(room);
        // Cut on a character boundary, so the text stays valid UTF-8.
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        self.bytes[self.len..self.len + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len += n;
        Ok(())
    }
}

thread_local! {
    static LAST: RefCell<Buffer> = const {
        RefCell::new(Buffer {
            bytes: [0; CAPACITY],
            len: 0,
        })
    };
}

/// Sets the calling thread's last error.
pub fn set(args: core::fmt::Arguments<'_>) {
    LAST.with(|b| {
        let mut b = b.borrow_mut();
        b.len = 0;
        let _ = b.write_fmt(args);
        let end = b.len;
        b.bytes[end] = 0;
    });
}

/// Clears the calling thread's last error.
pub fn clear() {
    LAST.with(|b| {
        let mut b = b.borrow_mut();
        b.len = 0;
        b.bytes[0] = 0;
    });
}

/// The calling thread's last error, NUL-terminated; valid until the thread's next call into
/// the library.
pub fn as_ptr() -> *const c_char {
    LAST.with(|b| b.borrow().bytes.as_ptr().cast())
}

/// The calling thread's last error as a Rust string (for tests).
pub fn text() -> String {
    LAST.with(|b| {
        let b = b.borrow();
        String::from_utf8_lossy(&b.bytes[..b.len]).into_owned()
    })
}
